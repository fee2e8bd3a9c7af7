//! Writing MCAP files of ROS 2 messages (CDR, `ros2msg` schemas embedded).

use crate::msg::{self, CdrError};
use crate::schema::MsgDef;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// Why a bag could not be written.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    #[error("cannot create {path}: {source}")]
    Create { path: PathBuf, source: std::io::Error },
    #[error("{path}: {source}")]
    Mcap { path: PathBuf, source: mcap::McapError },
    #[error("{topic}: {source}")]
    Encode { topic: String, source: CdrError },
}

/// An MCAP file being written: one channel per topic, created on first use.
pub struct BagWriter {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    channels: HashMap<String, (u16, u32)>,
    schemas: HashMap<&'static str, u16>,
    messages: u64,
}

impl BagWriter {
    /// Creates (truncates) `path`; chunks are zstd-compressed, as `ros2 bag` writes them.
    pub fn create(path: &Path) -> Result<Self, WriteError> {
        let file = File::create(path).map_err(|source| WriteError::Create { path: path.into(), source })?;
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("graft-bag ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|source| WriteError::Mcap { path: path.into(), source })?;
        Ok(Self { path: path.into(), writer, channels: HashMap::new(), schemas: HashMap::new(), messages: 0 })
    }

    fn mcap_error(&self, source: mcap::McapError) -> WriteError {
        WriteError::Mcap { path: self.path.clone(), source }
    }

    /// Writes `msg` (of type `def`) on `topic` at `log_time_ns`.
    pub fn write<T: Serialize>(
        &mut self,
        topic: &str,
        def: &MsgDef,
        log_time_ns: u64,
        msg: &T,
    ) -> Result<(), WriteError> {
        let data = msg::encode(msg).map_err(|source| WriteError::Encode { topic: topic.into(), source })?;
        self.write_raw(topic, def, log_time_ns, &data)
    }

    /// Writes an already encoded CDR payload.
    pub fn write_raw(
        &mut self,
        topic: &str,
        def: &MsgDef,
        log_time_ns: u64,
        data: &[u8],
    ) -> Result<(), WriteError> {
        let channel_id = match self.channels.get(topic) {
            Some(&(id, _)) => id,
            None => {
                let schema_id = match self.schemas.get(def.name) {
                    Some(&id) => id,
                    None => {
                        let id = self
                            .writer
                            .add_schema(def.name, "ros2msg", def.schema_text().as_bytes())
                            .map_err(|e| self.mcap_error(e))?;
                        self.schemas.insert(def.name, id);
                        id
                    }
                };
                let mut metadata = BTreeMap::new();
                // What `ros2 bag` records; readers that replay into ROS use it.
                metadata.insert("offered_qos_profiles".to_string(), String::new());
                let id = self
                    .writer
                    .add_channel(schema_id, topic, "cdr", &metadata)
                    .map_err(|e| self.mcap_error(e))?;
                self.channels.insert(topic.to_string(), (id, 0));
                id
            }
        };
        let entry = self.channels.get_mut(topic).expect("the channel was added above");
        entry.1 += 1;
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: entry.1,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        self.writer.write_to_known_channel(&header, data).map_err(|e| self.mcap_error(e))?;
        self.messages += 1;
        Ok(())
    }

    /// Messages written so far.
    pub fn messages(&self) -> u64 {
        self.messages
    }

    /// Writes the summary and index and closes the file.
    pub fn finish(mut self) -> Result<u64, WriteError> {
        self.writer.finish().map_err(|e| self.mcap_error(e))?;
        let path = self.path.clone();
        let messages = self.messages;
        std::io::Write::flush(&mut self.writer.into_inner())
            .map_err(|source| WriteError::Create { path, source })?;
        Ok(messages)
    }
}
