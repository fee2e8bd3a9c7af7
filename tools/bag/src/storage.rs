//! Where a bag's messages are: a single `.mcap` or `.db3` file, or the rosbag2 folder that
//! `ros2 bag record` writes (metadata.yaml beside its storage files, split bags in order).

use rusqlite::{Connection, OpenFlags};
use std::collections::HashMap;
use std::path::{Component, Path, PathBuf};

/// A rosbag2 storage format.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Storage {
    /// MCAP (rosbag2's default from Iron on).
    Mcap,
    /// SQLite (`.db3`, rosbag2's default up to Humble).
    Sqlite3,
}

/// One storage file of a bag.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BagFile {
    /// The file (inside the folder, for a rosbag2 folder).
    pub path: PathBuf,
    /// Its format.
    pub storage: Storage,
}

/// Why a bag's files cannot be found.
#[derive(Debug, thiserror::Error)]
pub enum OpenError {
    /// The path, its metadata.yaml or a single file's first bytes could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// What could not be read.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A folder without metadata.yaml.
    #[error(
        "{path} is a folder without metadata.yaml, so not a rosbag2 folder (`ros2 bag record` writes one)"
    )]
    NoMetadata {
        /// The folder.
        path: PathBuf,
    },
    /// metadata.yaml is too large, not YAML, not rosbag2's, or lists files the folder does not
    /// have (or paths outside it).
    #[error("{path}: {detail}")]
    BadMetadata {
        /// The metadata.yaml.
        path: PathBuf,
        /// What is wrong with it.
        detail: String,
    },
    /// metadata.yaml names a storage other than `mcap` or `sqlite3`.
    #[error("{path}: storage `{found}` is not one graft-bag reads (mcap, sqlite3)")]
    UnknownStorage {
        /// The folder.
        path: PathBuf,
        /// The `storage_identifier` it names.
        found: String,
    },
    /// The bag is rosbag2-compressed (per file or per message), which graft-bag does not read.
    #[error(
        "{path}: compressed rosbag2 {mode}s ({format}) are not read; decompress with \
         `ros2 bag convert` first"
    )]
    Compressed {
        /// The folder.
        path: PathBuf,
        /// `compression_mode`, lower case: `file` or `message`.
        mode: String,
        /// `compression_format`, e.g. `zstd`.
        format: String,
    },
}

/// The largest metadata.yaml read (rosbag2 writes a few KB, one entry per topic and file).
const MAX_METADATA_BYTES: u64 = 16 << 20;

/// The storage files of the bag at `path`, in the order their messages are read.
pub fn bag_files(path: &Path) -> Result<Vec<BagFile>, OpenError> {
    let io = |source| OpenError::Io { path: path.into(), source };
    if !std::fs::metadata(path).map_err(io)?.is_dir() {
        return Ok(vec![BagFile { path: path.into(), storage: sniff(path)? }]);
    }
    let metadata = path.join("metadata.yaml");
    let meta = std::fs::metadata(&metadata).map_err(|_| OpenError::NoMetadata { path: path.into() })?;
    let bad = |detail: String| OpenError::BadMetadata { path: metadata.clone(), detail };
    if meta.len() > MAX_METADATA_BYTES {
        return Err(bad(format!("{} bytes, more than a rosbag2 folder's metadata ever has", meta.len())));
    }
    let text = std::fs::read_to_string(&metadata)
        .map_err(|source| OpenError::Io { path: metadata.clone(), source })?;
    let docs = yaml_rust2::YamlLoader::load_from_str(&text).map_err(|e| bad(format!("not YAML: {e}")))?;
    let info = &docs.first().ok_or_else(|| bad("empty".into()))?["rosbag2_bagfile_information"];
    if info.is_badvalue() {
        return Err(bad("no `rosbag2_bagfile_information`".into()));
    }
    let text_of = |key: &str| info[key].as_str().unwrap_or_default().to_string();
    let mode = text_of("compression_mode");
    if !mode.is_empty() {
        return Err(OpenError::Compressed {
            path: path.into(),
            mode: mode.to_lowercase(),
            format: text_of("compression_format"),
        });
    }
    let storage = match text_of("storage_identifier").as_str() {
        "mcap" => Storage::Mcap,
        "sqlite3" => Storage::Sqlite3,
        other => return Err(OpenError::UnknownStorage { path: path.into(), found: other.into() }),
    };
    let names = info["relative_file_paths"].as_vec().ok_or_else(|| bad("no `relative_file_paths`".into()))?;
    let mut files = Vec::with_capacity(names.len());
    for name in names {
        let name = name.as_str().ok_or_else(|| bad("a file path that is not a string".into()))?;
        let relative = Path::new(name);
        // rosbag2 writes plain names beside metadata.yaml; nothing may point elsewhere.
        if !relative.components().all(|c| matches!(c, Component::Normal(_))) {
            return Err(bad(format!("`{name}` is not a path inside the folder")));
        }
        let file = path.join(relative);
        if !file.is_file() {
            return Err(bad(format!("lists `{name}`, which the folder does not have")));
        }
        files.push(BagFile { path: file, storage });
    }
    if files.is_empty() {
        return Err(bad("lists no storage files".into()));
    }
    Ok(files)
}

/// A single file's storage, from its first bytes (a file that is neither is left to the MCAP
/// reader, which says what it is instead).
fn sniff(path: &Path) -> Result<Storage, OpenError> {
    use std::io::Read;
    let mut start = [0u8; 16];
    let mut file = std::fs::File::open(path).map_err(|source| OpenError::Io { path: path.into(), source })?;
    let n = file.read(&mut start).map_err(|source| OpenError::Io { path: path.into(), source })?;
    Ok(if start[..n].starts_with(SQLITE_MAGIC) { Storage::Sqlite3 } else { Storage::Mcap })
}

/// The first 16 bytes of every SQLite 3 database file: how a `.db3` bag is told from MCAP.
pub const SQLITE_MAGIC: &[u8] = b"SQLite format 3\0";

/// A topic of an sqlite3 bag.
#[derive(Debug, Clone)]
pub struct SqliteTopic {
    /// The topic, e.g. `/lidar/points`.
    pub name: String,
    /// Its message type, e.g. `sensor_msgs/msg/PointCloud2`.
    pub type_name: String,
    /// How its messages are serialised: `cdr` for ROS 2 bags.
    pub serialization_format: String,
}

/// Why an sqlite3 bag could not be read.
#[derive(Debug, thiserror::Error)]
pub enum SqliteError<E> {
    /// SQLite could not open or query the file (not SQLite, not a rosbag2 schema, damaged).
    #[error("{path} is not a readable rosbag2 sqlite3 file: {source}")]
    Sqlite {
        /// The file.
        path: PathBuf,
        /// SQLite's error.
        source: rusqlite::Error,
    },
    /// A message row names a topic id the `topics` table does not have.
    #[error("{path}: a message on topic id {topic_id}, which its topics table does not have")]
    UnknownTopic {
        /// The file.
        path: PathBuf,
        /// The message's `topic_id`.
        topic_id: i64,
    },
    /// The message handler returned an error.
    #[error(transparent)]
    Handler(E),
}

/// Calls `on_message` for every message of the sqlite3 bag `path` in stamp order (as
/// rosbag2 plays it), with its topic. Opened read-only; SQLite checks the file itself.
pub fn for_each_sqlite_message<E>(
    path: &Path,
    mut on_message: impl FnMut(&SqliteTopic, &[u8]) -> Result<(), E>,
) -> Result<(), SqliteError<E>> {
    let sql = |source| SqliteError::Sqlite { path: path.into(), source };
    let db =
        Connection::open_with_flags(path, OpenFlags::SQLITE_OPEN_READ_ONLY | OpenFlags::SQLITE_OPEN_NO_MUTEX)
            .map_err(sql)?;
    let mut topics = HashMap::new();
    let mut query = db.prepare("SELECT id, name, type, serialization_format FROM topics").map_err(sql)?;
    let mut rows = query.query([]).map_err(sql)?;
    while let Some(row) = rows.next().map_err(sql)? {
        let topic = SqliteTopic {
            name: row.get(1).map_err(sql)?,
            type_name: row.get(2).map_err(sql)?,
            serialization_format: row.get(3).map_err(sql)?,
        };
        topics.insert(row.get::<_, i64>(0).map_err(sql)?, topic);
    }
    let mut query = db.prepare("SELECT topic_id, data FROM messages ORDER BY timestamp, id").map_err(sql)?;
    let mut rows = query.query([]).map_err(sql)?;
    while let Some(row) = rows.next().map_err(sql)? {
        let topic_id: i64 = row.get(0).map_err(sql)?;
        let topic = topics.get(&topic_id).ok_or(SqliteError::UnknownTopic { path: path.into(), topic_id })?;
        let data = row.get_ref(1).map_err(sql)?.as_blob().map_err(|e| sql(e.into()))?;
        on_message(topic, data).map_err(SqliteError::Handler)?;
    }
    Ok(())
}
