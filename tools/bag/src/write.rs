//! Writing bags of ROS 2 messages (CDR, `ros2msg` schemas embedded): a single `.mcap` file,
//! or a rosbag2 folder as `ros2 bag record` writes one (its MCAP storage file beside a
//! metadata.yaml), so that the ROS 2 tools open it.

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
    /// A file or folder of the bag could not be created or written.
    #[error("cannot create {path}: {source}")]
    Create {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The MCAP writer failed (writing a record, a schema or channel, or finishing the file).
    #[error("{path}: {source}")]
    Mcap {
        /// The MCAP file.
        path: PathBuf,
        /// The mcap crate's error.
        source: mcap::McapError,
    },
    /// A message could not be serialised as CDR.
    #[error("{topic}: {source}")]
    Encode {
        /// The topic it was for.
        topic: String,
        /// The serialisation error.
        source: CdrError,
    },
    /// The output names a folder that already holds files.
    #[error("{path} exists and is not empty: a rosbag2 folder is written into a new one")]
    FolderNotEmpty {
        /// The folder.
        path: PathBuf,
    },
}

/// What the output is: a path ending in `.mcap` is one file, anything else a rosbag2 folder.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Layout {
    File,
    /// The folder; the MCAP file inside it is `path`.
    Folder(PathBuf),
}

/// An MCAP file being written: one channel per topic, created on first use.
pub struct BagWriter {
    path: PathBuf,
    layout: Layout,
    writer: mcap::Writer<BufWriter<File>>,
    /// Per topic: channel id, messages written, type name.
    channels: HashMap<String, (u16, u32, &'static str)>,
    schemas: HashMap<&'static str, u16>,
    messages: u64,
    /// The first and last log time written (ns).
    span: Option<(u64, u64)>,
}

impl BagWriter {
    /// Creates (truncates) `path` when it ends in `.mcap`, else the rosbag2 folder `path`
    /// (new, or empty) with `<name>_0.mcap` inside; chunks are zstd-compressed, as `ros2 bag`
    /// writes them.
    pub fn create(out: &Path) -> Result<Self, WriteError> {
        let create = |source| WriteError::Create { path: out.into(), source };
        let (path, layout) = if out.extension().is_some_and(|e| e == "mcap") {
            (out.to_path_buf(), Layout::File)
        } else {
            if std::fs::read_dir(out).is_ok_and(|mut entries| entries.next().is_some()) {
                return Err(WriteError::FolderNotEmpty { path: out.into() });
            }
            std::fs::create_dir_all(out).map_err(create)?;
            let name =
                out.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "bag".into());
            (out.join(format!("{name}_0.mcap")), Layout::Folder(out.to_path_buf()))
        };
        let file = File::create(&path).map_err(|source| WriteError::Create { path: path.clone(), source })?;
        let writer = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("graft-bag ", env!("CARGO_PKG_VERSION")))
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|source| WriteError::Mcap { path: path.clone(), source })?;
        Ok(Self {
            path,
            layout,
            writer,
            channels: HashMap::new(),
            schemas: HashMap::new(),
            messages: 0,
            span: None,
        })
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
            Some(&(id, _, _)) => id,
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
                self.channels.insert(topic.to_string(), (id, 0, def.name));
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
        self.span = Some(
            self.span.map_or((log_time_ns, log_time_ns), |(a, b)| (a.min(log_time_ns), b.max(log_time_ns))),
        );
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
        let (layout, channels, span) = (self.layout.clone(), std::mem::take(&mut self.channels), self.span);
        std::io::Write::flush(&mut self.writer.into_inner())
            .map_err(|source| WriteError::Create { path: path.clone(), source })?;
        if let Layout::Folder(folder) = layout {
            let file = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let yaml = metadata_yaml(&file, &channels, span, messages);
            let at = folder.join("metadata.yaml");
            std::fs::write(&at, yaml).map_err(|source| WriteError::Create { path: at, source })?;
        }
        Ok(messages)
    }
}

/// rosbag2's metadata.yaml (version 8, as Jazzy writes it) for one MCAP storage file.
fn metadata_yaml(
    file: &str,
    channels: &HashMap<String, (u16, u32, &'static str)>,
    span: Option<(u64, u64)>,
    messages: u64,
) -> String {
    // Single-quoted YAML scalars: only a quote needs escaping (doubled).
    let quote = |s: &str| format!("'{}'", s.replace('\'', "''"));
    let (start, end) = span.unwrap_or((0, 0));
    let duration = end - start;
    let mut topics: Vec<_> = channels.iter().collect();
    topics.sort_by_key(|(_, (id, _, _))| *id);
    let mut out = String::from("rosbag2_bagfile_information:\n  version: 8\n  storage_identifier: mcap\n");
    out += &format!("  duration:\n    nanoseconds: {duration}\n");
    out += &format!("  starting_time:\n    nanoseconds_since_epoch: {start}\n");
    out += &format!("  message_count: {messages}\n  topics_with_message_count:\n");
    for (topic, (_, count, type_name)) in topics {
        out += &format!(
            "    - topic_metadata:\n        name: {}\n        type: {}\n        serialization_format: cdr\n        \
             offered_qos_profiles: ''\n        type_description_hash: ''\n      message_count: {count}\n",
            quote(topic),
            quote(type_name)
        );
    }
    out += "  compression_format: ''\n  compression_mode: ''\n";
    out += &format!("  relative_file_paths:\n    - {}\n", quote(file));
    out += &format!(
        "  files:\n    - path: {}\n      starting_time:\n        nanoseconds_since_epoch: {start}\n      \
         duration:\n        nanoseconds: {duration}\n      message_count: {messages}\n",
        quote(file)
    );
    out += "  custom_data: ~\n  ros_distro: ''\n";
    out
}
