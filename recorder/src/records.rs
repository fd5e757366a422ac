//! A bounded record reader over a whole MCAP file in memory.
//!
//! `mcap`'s own flattening readers (`ChunkFlattener`, `MessageStream`) set
//! no record-length limit, so a corrupt length field can overflow or
//! allocate without bound. This drives the sans-IO reader with a limit, so a
//! damaged file is an error, never a panic.

use mcap::McapResult;
use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};

/// Largest record (inside or outside a chunk) accepted: the file size, or
/// 1 GiB for small files whose chunks decompress to large messages.
fn record_limit(file_len: usize) -> usize {
    file_len.max(1 << 30)
}

/// Every record of an MCAP file in order, with chunks unpacked. The end
/// magic is not required: a file cut short reads up to where it ends.
pub(crate) struct Records<'a> {
    buf: &'a [u8],
    reader: LinearReader,
}

impl<'a> Records<'a> {
    pub(crate) fn new(buf: &'a [u8]) -> Self {
        let options = LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_emit_chunks(false)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(record_limit(buf.len()));
        Self {
            buf,
            reader: LinearReader::new_with_options(options),
        }
    }
}

impl Iterator for Records<'_> {
    type Item = McapResult<Record<'static>>;

    fn next(&mut self) -> Option<Self::Item> {
        while let Some(event) = self.reader.next_event() {
            match event {
                Ok(LinearReadEvent::ReadRequest(need)) => {
                    let len = need.min(self.buf.len());
                    self.reader.insert(len).copy_from_slice(&self.buf[..len]);
                    self.reader.notify_read(len);
                    self.buf = &self.buf[len..];
                }
                Ok(LinearReadEvent::Record { data, opcode }) => {
                    return Some(mcap::parse_record(opcode, data).map(Record::into_owned));
                }
                Err(e) => return Some(Err(e)),
            }
        }
        None
    }
}
