//! Reading the messages of an MCAP file in file order, with every allocation bounded.
//!
//! `mcap::MessageStream` sets no record-length limit on the records inside chunks: a record
//! that claims `u64::MAX` bytes overflows its arithmetic (a panic), one that claims 1 TiB
//! aborts the process on a failed allocation. Here mcap's sans-io `LinearReader` runs with a
//! limit of [`MAX_RECORD_BYTES`] for any one record (top level or inside a chunk), and is fed
//! only the bytes the file has, so a record is bounded by both the cap and the file (and, in
//! a compressed chunk, by what its data decompresses to).

use mcap::records::Record;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::HashMap;

/// The largest record graft-bag reads: one message, so the largest image or scan a bag may
/// hold (graft's limits are 2048x1024 rgb8 = 6 MiB and 262,144 points; a configured limit
/// of 2 M points of 32 bytes is 64 MiB), with room to spare.
pub const MAX_RECORD_BYTES: usize = 256 << 20;

/// The channel a message was published on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Channel {
    /// The topic, e.g. `/camera/left/image_rect`.
    pub topic: String,
    /// The schema's name (`sensor_msgs/msg/Image`); empty without a schema.
    pub type_name: String,
    /// How its messages are serialised: `cdr` for ROS 2 bags.
    pub message_encoding: String,
}

/// Why reading stopped before the end of the file.
#[derive(Debug)]
pub enum Stop<E> {
    /// The file does not start as an MCAP file does.
    NotMcap(String),
    /// The file is damaged (or truncated) from here on.
    Damaged(String),
    /// The message handler returned an error.
    Handler(E),
}

/// Calls `on_message` for every message of `file`, in file order (chunks decompressed as
/// they come), with its channel.
pub fn for_each_message<E>(
    file: &[u8],
    mut on_message: impl FnMut(&Channel, &[u8]) -> Result<(), E>,
) -> Result<(), Stop<E>> {
    if !file.starts_with(mcap::MAGIC) {
        let start = &file[..file.len().min(mcap::MAGIC.len())];
        return Err(Stop::NotMcap(format!("it starts with {start:02x?}, not MCAP's magic")));
    }
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default().with_skip_end_magic(true).with_record_length_limit(MAX_RECORD_BYTES),
    );
    let mut fed = 0usize;
    let mut schemas: HashMap<u16, String> = HashMap::new();
    let mut channels: HashMap<u16, Channel> = HashMap::new();
    while let Some(event) = reader.next_event() {
        let event = match event {
            Ok(event) => event,
            Err(e) => return Err(Stop::Damaged(e.to_string())),
        };
        match event {
            LinearReadEvent::ReadRequest(wanted) => {
                // Never more than the file has: a length field cannot make this allocate.
                let n = wanted.min(file.len() - fed);
                reader.insert(n).copy_from_slice(&file[fed..fed + n]);
                reader.notify_read(n); // 0 at the end of the file: the reader reports EOF
                fed += n;
            }
            LinearReadEvent::Record { opcode, data } => {
                match mcap::parse_record(opcode, data).map_err(|e| Stop::Damaged(e.to_string()))? {
                    Record::Schema { header, .. } => {
                        schemas.insert(header.id, header.name);
                    }
                    Record::Channel(channel) => {
                        let type_name = schemas.get(&channel.schema_id).cloned().unwrap_or_default();
                        if channel.schema_id != 0 && !schemas.contains_key(&channel.schema_id) {
                            return Err(Stop::Damaged(format!(
                                "channel {} ({}) refers to schema {}, which the file has not defined",
                                channel.id, channel.topic, channel.schema_id
                            )));
                        }
                        channels.insert(
                            channel.id,
                            Channel {
                                topic: channel.topic,
                                type_name,
                                message_encoding: channel.message_encoding,
                            },
                        );
                    }
                    Record::Message { header, data } => {
                        let Some(channel) = channels.get(&header.channel_id) else {
                            return Err(Stop::Damaged(format!(
                                "a message on channel {}, which the file has not defined",
                                header.channel_id
                            )));
                        };
                        on_message(channel, &data).map_err(Stop::Handler)?;
                    }
                    _ => {}
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    // Hostile files (huge record lengths, not MCAP at all): tests/hostile.rs, as a library
    // and as a process under an address-space limit.

    #[test]
    fn messages_of_a_written_file_come_back_with_their_channels() {
        let mut out = std::io::Cursor::new(Vec::new());
        let mut writer = mcap::Writer::new(&mut out).unwrap();
        let schema = writer.add_schema("pkg/msg/T", "ros2msg", b"int32 a").unwrap();
        let channel = writer.add_channel(schema, "/t", "cdr", &Default::default()).unwrap();
        for i in 0..3u8 {
            let header = mcap::records::MessageHeader {
                channel_id: channel,
                sequence: 0,
                log_time: 0,
                publish_time: 0,
            };
            writer.write_to_known_channel(&header, &[i]).unwrap();
        }
        writer.finish().unwrap();
        drop(writer);
        let bytes = out.into_inner();
        let mut seen = Vec::new();
        for_each_message::<()>(&bytes, |c, data| {
            seen.push((c.topic.clone(), c.type_name.clone(), data.to_vec()));
            Ok(())
        })
        .unwrap();
        let want: Vec<_> = (0..3u8).map(|i| ("/t".to_string(), "pkg/msg/T".to_string(), vec![i])).collect();
        assert_eq!(seen, want);
    }
}
