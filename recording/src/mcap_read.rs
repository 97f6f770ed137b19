//! An MCAP file's messages, read with a bound on every record: the `mcap` crate's own sans-io
//! reader (`mcap::sans_io::LinearReader`), with its record length limit set.
//!
//! `mcap::MessageStream` sets no limit on the records inside a chunk, and reserves whatever
//! length a record there claims before it has decompressed it: a 14 kB file whose chunk held
//! a record claiming 8e18 bytes aborted `hexapod replay` and `hexapod plot` ("memory allocation
//! of 8028075772678730257 bytes failed"; found by the `recording` fuzz target). This reader
//! refuses such a record ([`MAX_RECORD_BYTES`]), and otherwise yields what `MessageStream`
//! yields: every message with its channel and schema, in file order, up to the data's end. As
//! `MessageStream` does, it refuses a channel or schema id given to two different ones: the
//! `mcap` writer panics on such a channel, and `hexapod record --recover` writes what this reads.

use std::borrow::Cow;
use std::collections::HashMap;
use std::sync::Arc;

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::{Channel, McapError, Message, Schema};

/// The longest record read: 64 MiB, some fifty times the longest message the stack has sent
/// (an older recording's JSON depth cloud, 1.2 MB). Chunks are not records in this sense: a
/// chunk may be any length, its records each at most this.
pub const MAX_RECORD_BYTES: usize = 64 << 20;

/// The messages of an MCAP file's bytes.
pub struct Messages<'a> {
    rest: &'a [u8],
    reader: LinearReader,
    schemas: HashMap<u16, Arc<Schema<'static>>>,
    channels: HashMap<u16, Arc<Channel<'static>>>,
    done: bool,
}

impl<'a> Messages<'a> {
    /// The messages of `bytes`; an error if they do not start as an MCAP file does.
    pub fn new(bytes: &'a [u8]) -> Result<Self, McapError> {
        if !bytes.starts_with(mcap::MAGIC) {
            return Err(McapError::BadMagic);
        }
        Ok(Self {
            rest: bytes,
            reader: LinearReader::new_with_options(
                LinearReaderOptions::default().with_record_length_limit(MAX_RECORD_BYTES),
            ),
            schemas: HashMap::new(),
            channels: HashMap::new(),
            done: false,
        })
    }

    fn next_message(&mut self) -> Option<Result<Message<'static>, McapError>> {
        loop {
            let (opcode, data) = match self.reader.next_event()? {
                Err(e) => return Some(Err(e)),
                Ok(LinearReadEvent::ReadRequest(wanted)) => {
                    let len = wanted.min(self.rest.len());
                    self.reader.insert(len).copy_from_slice(&self.rest[..len]);
                    self.reader.notify_read(len);
                    self.rest = &self.rest[len..];
                    continue;
                }
                Ok(LinearReadEvent::Record { data, opcode }) => (opcode, data),
            };
            match mcap::parse_record(opcode, data) {
                Err(e) => return Some(Err(e)),
                Ok(Record::Schema { header, data }) => {
                    let schema = Schema {
                        id: header.id,
                        name: header.name,
                        encoding: header.encoding,
                        data: Cow::Owned(data.into_owned()),
                    };
                    // A summary repeats a schema; one id for two schemas is no recording's.
                    match self.schemas.get(&schema.id) {
                        Some(known) if **known != schema => {
                            return Some(Err(McapError::ConflictingSchemas(schema.name)))
                        }
                        Some(_) => {}
                        None => {
                            self.schemas.insert(schema.id, Arc::new(schema));
                        }
                    }
                }
                Ok(Record::Channel(channel)) => {
                    let schema = match channel.schema_id {
                        0 => None,
                        id => match self.schemas.get(&id) {
                            Some(schema) => Some(schema.clone()),
                            None => return Some(Err(McapError::UnknownSchema(channel.topic, id))),
                        },
                    };
                    let channel = Channel {
                        id: channel.id,
                        topic: channel.topic,
                        schema,
                        message_encoding: channel.message_encoding,
                        metadata: channel.metadata,
                    };
                    match self.channels.get(&channel.id) {
                        Some(known) if **known != channel => {
                            return Some(Err(McapError::ConflictingChannels(channel.topic)))
                        }
                        Some(_) => {}
                        None => {
                            self.channels.insert(channel.id, Arc::new(channel));
                        }
                    }
                }
                Ok(Record::Message { header, data }) => {
                    let Some(channel) = self.channels.get(&header.channel_id) else {
                        return Some(Err(McapError::UnknownChannel(
                            header.sequence,
                            header.channel_id,
                        )));
                    };
                    return Some(Ok(Message {
                        channel: channel.clone(),
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data: Cow::Owned(data.into_owned()),
                    }));
                }
                // The summary after it repeats what the data held.
                Ok(Record::DataEnd(_)) => return None,
                Ok(_) => {}
            }
        }
    }
}

impl Iterator for Messages<'_> {
    type Item = Result<Message<'static>, McapError>;

    /// The next message; after an error or the data's end, `None`.
    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        let next = self.next_message();
        self.done = !matches!(next, Some(Ok(_)));
        next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Channel record 1 on `topic`: no schema, encoding "json", no metadata.
    fn channel_record(out: &mut Vec<u8>, topic: &str) {
        let mut channel = Vec::new();
        channel.extend(1u16.to_le_bytes());
        channel.extend(0u16.to_le_bytes());
        for s in [topic, "json"] {
            channel.extend((s.len() as u32).to_le_bytes());
            channel.extend(s.as_bytes());
        }
        channel.extend(0u32.to_le_bytes());
        out.push(0x04);
        out.extend((channel.len() as u64).to_le_bytes());
        out.extend(channel);
    }

    /// A file with one channel and one message in a zstd chunk, as the recorder writes them,
    /// and whatever `records` adds to the chunk's records before it is compressed.
    fn file_with_chunk(records: impl FnOnce(&mut Vec<u8>)) -> Vec<u8> {
        let mut out = mcap::MAGIC.to_vec();
        let record = |out: &mut Vec<u8>, opcode: u8, body: &[u8]| {
            out.push(opcode);
            out.extend((body.len() as u64).to_le_bytes());
            out.extend(body);
        };
        // Header: profile "", library "".
        record(&mut out, 0x01, &[0; 8]);
        let mut inner = Vec::new();
        channel_record(&mut inner, "t");
        // Message on channel 1, sequence 1, log time 5, publish time 5, data "{}".
        let mut message = Vec::new();
        message.extend(1u16.to_le_bytes());
        message.extend(1u32.to_le_bytes());
        message.extend(5u64.to_le_bytes());
        message.extend(5u64.to_le_bytes());
        message.extend(b"{}");
        record(&mut inner, 0x05, &message);
        records(&mut inner);
        // Chunk: start, end, uncompressed size, crc 0 (none), compression, records.
        let mut chunk = Vec::new();
        chunk.extend(5u64.to_le_bytes());
        chunk.extend(5u64.to_le_bytes());
        chunk.extend((inner.len() as u64).to_le_bytes());
        chunk.extend(0u32.to_le_bytes());
        let compressed = zstd::encode_all(&inner[..], 3).unwrap();
        chunk.extend(4u32.to_le_bytes());
        chunk.extend(b"zstd");
        chunk.extend((compressed.len() as u64).to_le_bytes());
        chunk.extend(&compressed);
        record(&mut out, 0x06, &chunk);
        // Data end (crc 0), footer, magic.
        record(&mut out, 0x0f, &0u32.to_le_bytes());
        record(&mut out, 0x02, &[0; 20]);
        out.extend(mcap::MAGIC);
        out
    }

    #[test]
    fn a_whole_file_gives_what_mcap_s_own_stream_gives() {
        let bytes = file_with_chunk(|_| {});
        let ours: Vec<_> = Messages::new(&bytes)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        let theirs: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(ours, theirs);
        assert_eq!(ours.len(), 1);
        assert_eq!(
            (ours[0].channel.topic.as_str(), &ours[0].data[..]),
            ("t", &b"{}"[..])
        );
    }

    #[test]
    fn a_record_in_a_chunk_claiming_more_than_the_limit_is_an_error_not_an_allocation() {
        // A second message whose length says 8e18 bytes, with nothing behind it (which
        // `mcap::MessageStream` would reserve, and abort).
        let bytes = file_with_chunk(|inner| {
            inner.push(0x05);
            inner.extend(8_028_075_772_678_730_257u64.to_le_bytes());
        });
        let read: Vec<_> = Messages::new(&bytes).unwrap().collect();
        assert_eq!(read.len(), 2, "{read:?}");
        assert!(read[0].is_ok());
        assert!(
            matches!(read[1], Err(McapError::RecordTooLarge { opcode: 0x05, .. })),
            "{:?}",
            read[1]
        );
    }

    #[test]
    fn bytes_that_are_not_mcap_are_refused_at_once_and_a_message_of_no_channel_is_an_error() {
        assert!(matches!(
            Messages::new(b"PK\x03\x04"),
            Err(McapError::BadMagic)
        ));
        let bytes = file_with_chunk(|inner| {
            let mut message = Vec::new();
            message.extend(9u16.to_le_bytes());
            message.extend([0; 20]);
            inner.push(0x05);
            inner.extend((message.len() as u64).to_le_bytes());
            inner.extend(message);
        });
        let read: Vec<_> = Messages::new(&bytes).unwrap().collect();
        assert!(
            matches!(read[1], Err(McapError::UnknownChannel(0, 9))),
            "{read:?}"
        );
    }

    #[test]
    fn a_channel_id_given_to_another_channel_is_an_error() {
        // Channel 1 again, its topic "u": the first message was on "t".
        let bytes = file_with_chunk(|inner| channel_record(inner, "u"));
        let read: Vec<_> = Messages::new(&bytes).unwrap().collect();
        assert!(
            matches!(&read[1], Err(McapError::ConflictingChannels(topic)) if topic == "u"),
            "{read:?}"
        );
    }
}
