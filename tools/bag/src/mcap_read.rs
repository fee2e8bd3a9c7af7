//! Reading the messages of an MCAP file in file order, with every allocation bounded.
//!
//! `mcap::MessageStream` sets no record-length limit on the records inside chunks: a record
//! that claims `u64::MAX` bytes overflows its arithmetic (a panic), one that claims 1 TiB
//! aborts the process on a failed allocation. Here mcap's sans-io `LinearReader` runs with a
//! limit of [`MAX_RECORD_BYTES`] for any one record (top level or inside a chunk), and is fed
//! only the bytes the file has, so a record is bounded by both the cap and the file (and, in
//! a compressed chunk, by what its data decompresses to).

use mcap::records::op;
use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use std::collections::HashMap;

/// The largest record graft-bag reads: one message, so the largest image or scan a bag may
/// hold (graft's limits are 2048x1024 rgb8 = 6 MiB and 262,144 points; a configured limit
/// of 2 M points of 32 bytes is 64 MiB), with room to spare.
pub const MAX_RECORD_BYTES: usize = 256 << 20;

/// The fields of one record, read front to back; every length is checked against the bytes
/// left, so nothing is allocated for what a field merely declares. (mcap's own record parser
/// reserves a string's declared length first: a 40-byte record could ask for gigabytes.)
struct Fields<'a>(&'a [u8]);

impl<'a> Fields<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        if n > self.0.len() {
            return None;
        }
        let (head, rest) = self.0.split_at(n);
        self.0 = rest;
        Some(head)
    }
    fn u16(&mut self) -> Option<u16> {
        self.take(2).map(|b| u16::from_le_bytes([b[0], b[1]]))
    }
    fn u32(&mut self) -> Option<u32> {
        self.take(4).map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn u64(&mut self) -> Option<u64> {
        self.take(8).map(|b| u64::from_le_bytes(b.try_into().expect("8 bytes")))
    }
    /// A string: u32 byte length, then UTF-8.
    fn string(&mut self) -> Option<String> {
        let n = self.u32()? as usize;
        String::from_utf8(self.take(n)?.to_vec()).ok()
    }
}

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
                let damaged = |what: &str| {
                    Stop::Damaged(format!(
                        "a {what} record is malformed: {data_len} bytes",
                        data_len = data.len()
                    ))
                };
                match opcode {
                    op::SCHEMA => {
                        let mut f = Fields(data);
                        let (Some(id), Some(name)) = (f.u16(), f.string()) else {
                            return Err(damaged("schema"));
                        };
                        schemas.insert(id, name);
                    }
                    op::CHANNEL => {
                        let mut f = Fields(data);
                        let (Some(id), Some(schema_id), Some(topic), Some(message_encoding)) =
                            (f.u16(), f.u16(), f.string(), f.string())
                        else {
                            return Err(damaged("channel"));
                        };
                        let type_name = match schema_id {
                            0 => String::new(),
                            _ => schemas.get(&schema_id).cloned().ok_or_else(|| {
                                Stop::Damaged(format!(
                                    "channel {id} ({topic}) refers to schema {schema_id}, which the file has not defined"
                                ))
                            })?,
                        };
                        channels.insert(id, Channel { topic, type_name, message_encoding });
                    }
                    op::MESSAGE => {
                        let mut f = Fields(data);
                        // channel id, then sequence (u32), log and publish time (u64 each).
                        let (Some(channel_id), Some(_), Some(_), Some(_)) =
                            (f.u16(), f.u32(), f.u64(), f.u64())
                        else {
                            return Err(damaged("message"));
                        };
                        let Some(channel) = channels.get(&channel_id) else {
                            return Err(Stop::Damaged(format!(
                                "a message on channel {channel_id}, which the file has not defined"
                            )));
                        };
                        on_message(channel, f.0).map_err(Stop::Handler)?;
                    }
                    // Headers, indexes, statistics, attachments, metadata: not needed here.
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
