//! Reading a ROS 2 bag (a `.mcap` or `.db3` file, or a rosbag2 folder; CDR messages) into
//! graft's input frames.
//!
//! Each storage file is scanned once: an MCAP file read into memory whole, in file order
//! (its linear stream, chunks decompressed as they come), an sqlite3 file row by row in stamp
//! order. Each message is decoded as it is read, so peak memory is the largest file plus the
//! decoded frames. Frames are then paired by header stamp and ordered by
//! the left image's stamp, whatever order the file holds them in.

use crate::convert::{self, CameraImage, Unusable};
use crate::msg::{self, CameraInfo, CompressedImage, Image, PointCloud2, TfMessage, TransformStamped};
use crate::rectify::RectifyMap;
use crate::storage::{self, Storage};
use crate::{mcap_read, schema};
use graft_client::schemas::{LidarPoint, StereoCalibration};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The topics replay reads (each overridable on the command line).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topics {
    /// The left camera's images (`sensor_msgs/Image` or `CompressedImage`).
    pub left: String,
    /// The right camera's images (`sensor_msgs/Image` or `CompressedImage`).
    pub right: String,
    /// The left camera's `sensor_msgs/CameraInfo`.
    pub left_info: String,
    /// The right camera's `sensor_msgs/CameraInfo`.
    pub right_info: String,
    /// The LiDAR scans (`sensor_msgs/PointCloud2` with float32 x, y, z).
    pub lidar: String,
    /// The static transforms (`tf2_msgs/TFMessage`) that link the LiDAR to the left camera.
    pub tf_static: String,
    /// graft's exact calibration (`graft_msgs/msg/Calibration`), written by graft-bag.
    pub calibration: String,
}

impl Default for Topics {
    fn default() -> Self {
        Self {
            left: "/camera/left/image_rect".into(),
            right: "/camera/right/image_rect".into(),
            left_info: "/camera/left/camera_info".into(),
            right_info: "/camera/right/camera_info".into(),
            lidar: "/lidar/points".into(),
            tf_static: "/tf_static".into(),
            calibration: "/graft/calibration".into(),
        }
    }
}

/// How a bag is read.
#[derive(Debug, Clone)]
pub struct ReadOptions {
    /// The topics to read.
    pub topics: Topics,
    /// Left and right images whose stamps differ by at most this form a pair.
    pub pair_tolerance_ns: u64,
    /// The scan nearest to a pair's stamp is its LiDAR if within this.
    pub lidar_tolerance_ns: u64,
    /// Use `/graft/calibration` when the bag has it (else CameraInfo + `/tf_static`).
    pub graft_calibration: bool,
    /// How CameraInfo and `/tf_static` are read (see [`convert::CameraFrame`]).
    pub camera_frame: convert::CameraFrame,
    /// Whether the images are rectified here (from their CameraInfo) or already are.
    pub rectification: Rectification,
    /// Replay what precedes the damage of a truncated file instead of refusing it.
    pub allow_truncated: bool,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            topics: Topics::default(),
            pair_tolerance_ns: 5_000_000,
            lidar_tolerance_ns: 50_000_000,
            graft_calibration: true,
            camera_frame: convert::CameraFrame::Optical,
            rectification: Rectification::Auto,
            allow_truncated: false,
        }
    }
}

/// Whether replay rectifies the camera images (with maps from each camera's CameraInfo D, K,
/// R and P, built once) or takes them as rectified.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Rectification {
    /// When the left topic is an `image_raw` (stereo_image_proc's name for unrectified
    /// images).
    #[default]
    Auto,
    /// Always: the images are raw.
    On,
    /// Never: the images are rectified already (`image_rect`).
    Off,
}

/// Why a bag cannot be replayed at all.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// A storage file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A `.mcap` storage file does not start with MCAP's magic.
    #[error("{path} is not an MCAP file: {detail}")]
    NotMcap {
        /// The file.
        path: PathBuf,
        /// What it starts with instead (and what it looks like, when known).
        detail: String,
    },
    /// An MCAP file is damaged or ends early, and `allow_truncated` is off.
    #[error(
        "{path} is truncated or damaged after {read} messages ({last}): {detail}; \
         pass --allow-truncated to replay the messages before it"
    )]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Messages read before the damage.
        read: usize,
        /// The last message read, as `the last one #N on TOPIC`.
        last: String,
        /// The damage, as the MCAP reader saw it.
        detail: String,
    },
    /// A topic replay needs has no message.
    #[error("no message on {topic} ({kind}); topics in the bag: {available} (choose others with --{flag})")]
    MissingTopic {
        /// The topic.
        topic: String,
        /// The message type expected on it.
        kind: &'static str,
        /// The command-line flag (without `--`) that picks another topic.
        flag: &'static str,
        /// The bag's topics, each with its type and message count.
        available: String,
    },
    /// A topic replay reads carries another message type, or is not CDR.
    #[error("{topic} carries `{found}` in `{encoding}`, expected {expected} in cdr")]
    WrongType {
        /// The topic.
        topic: String,
        /// The type name its channel declares.
        found: String,
        /// Its message encoding.
        encoding: String,
        /// The type (or types, joined by `or`) replay takes there.
        expected: String,
    },
    /// The bag's storage files could not be found or told apart.
    #[error(transparent)]
    Open(#[from] storage::OpenError),
    /// Reading an sqlite3 storage file failed.
    #[error(transparent)]
    Sqlite(Box<storage::SqliteError<ReadError>>),
    /// No calibration could be had (none given, none in the bag, or it does not build); carries why.
    #[error("no calibration: {0}")]
    Calibration(String),
}

/// A message that was read but cannot be used, and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Skipped {
    /// The topic it came on.
    pub topic: String,
    /// 0-based index of the message on its topic.
    pub index: usize,
    /// A short class of the reason (counted in the summary).
    pub kind: &'static str,
    /// The full reason, for the log.
    pub reason: String,
}

impl std::fmt::Display for Skipped {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} message #{}: {}", self.topic, self.index, self.reason)
    }
}

/// One camera image of the bag.
#[derive(Debug, Clone)]
pub struct StampedImage {
    /// 0-based index of the message on its topic.
    pub index: usize,
    /// Its header stamp, in nanoseconds.
    pub stamp_ns: u64,
    /// Its header `frame_id`.
    pub frame_id: String,
    /// The image, packed (and rectified, when replay rectifies).
    pub image: CameraImage,
}

/// One LiDAR scan of the bag.
#[derive(Debug, Clone)]
pub struct StampedScan {
    /// 0-based index of the message on its topic.
    pub index: usize,
    /// Its header stamp, in nanoseconds.
    pub stamp_ns: u64,
    /// Its header `frame_id`: the LiDAR's frame.
    pub frame_id: String,
    /// The finite points, in the LiDAR frame.
    pub points: Vec<LidarPoint>,
    /// Points left out for a non-finite coordinate.
    pub non_finite: usize,
}

/// A left/right pair with the scan nearest in time (if one is near enough).
#[derive(Debug, Clone)]
pub struct InputFrame {
    /// The left image; its stamp orders the frames.
    pub left: StampedImage,
    /// The right image nearest the left one in stamp, within `pair_tolerance_ns` (each right
    /// image pairs once).
    pub right: StampedImage,
    /// The scan nearest the left stamp, within `lidar_tolerance_ns` (shared: a scan can serve
    /// several frames).
    pub lidar: Option<Arc<StampedScan>>,
}

/// Where the calibration came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CalibrationSource {
    /// `--calib`, a KITTI calib.txt.
    File,
    /// graft's own `/graft/calibration` message.
    Graft,
    /// CameraInfo `P` (and `R`) of both cameras and the `/tf_static` chain.
    Ros,
}

/// Everything replay takes from a bag.
#[derive(Debug)]
pub struct BagInputs {
    /// The frames, in the order of their left stamps.
    pub frames: Vec<InputFrame>,
    /// The rig's calibration.
    pub calibration: StereoCalibration,
    /// Where [`Self::calibration`] came from.
    pub calibration_source: CalibrationSource,
    /// Messages read but not used, each with its reason.
    pub skipped: Vec<Skipped>,
    /// Messages per topic, with their type.
    pub topics: BTreeMap<String, (String, usize)>,
    /// Set when the file was truncated and `allow_truncated` let it through.
    pub truncated: Option<String>,
}

#[derive(Default)]
struct Collected {
    lefts: Vec<StampedImage>,
    rights: Vec<StampedImage>,
    scans: Vec<Arc<StampedScan>>,
    left_info: Option<CameraInfo>,
    right_info: Option<CameraInfo>,
    transforms: Vec<TransformStamped>,
    graft_calibration: Option<StereoCalibration>,
    skipped: Vec<Skipped>,
    topics: BTreeMap<String, (String, usize)>,
}

impl Collected {
    /// Decodes one message of a topic replay reads (its type already checked) and keeps what
    /// replay needs of it; an unusable message is recorded with its reason.
    fn collect(&mut self, t: &Topics, topic: &str, type_name: &str, index: usize, data: &[u8]) {
        let skipped = &mut self.skipped;
        let unusable = |e: Unusable| Skipped {
            topic: topic.into(),
            index,
            kind: unusable_kind(&e),
            reason: e.to_string(),
        };
        if topic == t.left || topic == t.right {
            let (header, image) = if is_type(type_name, &schema::COMPRESSED_IMAGE) {
                let Some(img) = decode_or_skip::<CompressedImage>(data, topic, index, skipped) else {
                    return;
                };
                let image = convert::compressed_image(&img);
                (img.header, image)
            } else {
                let Some(img) = decode_or_skip::<Image>(data, topic, index, skipped) else { return };
                let image = convert::camera_image(&img);
                (img.header, image)
            };
            match image {
                Ok(image) => {
                    let stamped = StampedImage {
                        index,
                        stamp_ns: header.stamp.as_ns(),
                        frame_id: header.frame_id,
                        image,
                    };
                    if topic == t.left {
                        self.lefts.push(stamped)
                    } else {
                        self.rights.push(stamped)
                    }
                }
                Err(e) => skipped.push(unusable(e)),
            }
        } else if topic == t.lidar {
            let Some(cloud) = decode_or_skip::<PointCloud2>(data, topic, index, skipped) else { return };
            match convert::lidar_points(&cloud) {
                Ok((points, non_finite)) => self.scans.push(Arc::new(StampedScan {
                    index,
                    stamp_ns: cloud.header.stamp.as_ns(),
                    frame_id: cloud.header.frame_id,
                    points,
                    non_finite,
                })),
                Err(e) => skipped.push(unusable(e)),
            }
        } else if topic == t.left_info || topic == t.right_info {
            let Some(info) = decode_or_skip::<CameraInfo>(data, topic, index, skipped) else { return };
            let slot = if topic == t.left_info { &mut self.left_info } else { &mut self.right_info };
            slot.get_or_insert(info);
        } else if topic == t.tf_static {
            let Some(tf) = decode_or_skip::<TfMessage>(data, topic, index, skipped) else { return };
            self.transforms.extend(tf.transforms);
        } else if topic == t.calibration {
            let Some(cal) = decode_or_skip::<msg::Calibration>(data, topic, index, skipped) else { return };
            let cal = convert::calibration_from_msg(&cal);
            // Checked as graftd checks it: a bad one is skipped (and named), not replayed.
            match cal.check() {
                Ok(()) => {
                    self.graft_calibration.get_or_insert(cal);
                }
                Err(e) => skipped.push(Skipped {
                    topic: topic.into(),
                    index,
                    kind: "invalid calibration",
                    reason: e.to_string(),
                }),
            }
        }
    }
}

/// What to say about a file that is not an MCAP file: what it looks like instead.
fn not_a_bag(path: &Path, buf: &[u8], detail: String) -> ReadError {
    let looks_like = if buf.is_empty() { "an empty file".to_string() } else { detail };
    ReadError::NotMcap { path: path.into(), detail: looks_like }
}

fn decode_or_skip<T: for<'de> serde::Deserialize<'de>>(
    data: &[u8],
    topic: &str,
    index: usize,
    skipped: &mut Vec<Skipped>,
) -> Option<T> {
    match msg::decode(data) {
        Ok(m) => Some(m),
        Err(e) => {
            skipped.push(Skipped { topic: topic.into(), index, kind: "undecodable", reason: e.to_string() });
            None
        }
    }
}

/// Whether a bag's type name is `def`'s: ROS 2 writes `sensor_msgs/msg/Image`; ROS 1 style
/// `sensor_msgs/Image` is accepted too.
fn is_type(type_name: &str, def: &schema::MsgDef) -> bool {
    type_name == def.name || type_name == def.name.replace("/msg/", "/")
}

/// What replay reads of a bag's messages, whatever their storage.
struct Reader<'a> {
    options: &'a ReadOptions,
    /// The topics replay reads with the types each may carry.
    expected: [(&'a str, &'static [schema::MsgDef]); 7],
    collected: Collected,
}

impl Reader<'_> {
    /// One message: counted under its topic; checked for its type and decoded if replay
    /// reads its topic. Its index on the topic and a description for damage reports.
    fn message(
        &mut self,
        topic: &str,
        type_name: &str,
        encoding: &str,
        data: &[u8],
    ) -> Result<String, ReadError> {
        let c = &mut self.collected;
        let entry = c.topics.entry(topic.to_string()).or_insert((type_name.to_string(), 0));
        let index = entry.1;
        entry.1 += 1;
        let last = format!("the last one #{index} on {topic}");
        let Some(&(_, allowed)) = self.expected.iter().find(|(name, _)| *name == topic) else {
            return Ok(last);
        };
        if !allowed.iter().any(|def| is_type(type_name, def)) || encoding != "cdr" {
            return Err(ReadError::WrongType {
                topic: topic.into(),
                found: type_name.into(),
                encoding: encoding.into(),
                expected: allowed.iter().map(|d| d.name).collect::<Vec<_>>().join(" or "),
            });
        }
        c.collect(&self.options.topics, topic, type_name, index, data);
        Ok(last)
    }

    /// An MCAP file; its damage, if any, as the truncation warning (or the error without
    /// `allow_truncated`).
    fn mcap_file(&mut self, path: &Path) -> Result<Option<String>, ReadError> {
        let buf = std::fs::read(path).map_err(|source| ReadError::Io { path: path.into(), source })?;
        let mut read = 0usize;
        let mut last = String::from("none read");
        let mut damage = None;
        let outcome = mcap_read::for_each_message(&buf, |channel, data| {
            read += 1;
            last = self.message(&channel.topic, &channel.type_name, &channel.message_encoding, data)?;
            Ok(())
        });
        match outcome {
            Ok(()) => {}
            Err(mcap_read::Stop::Handler(e)) => return Err(e),
            Err(mcap_read::Stop::NotMcap(detail)) => return Err(not_a_bag(path, &buf, detail)),
            Err(mcap_read::Stop::Damaged(detail)) => damage = Some(detail),
        }
        const MAGIC_LEN: usize = 8;
        let ends_well = buf.len() >= 2 * MAGIC_LEN && buf[buf.len() - MAGIC_LEN..] == *mcap::MAGIC;
        if damage.is_none() && ends_well {
            return Ok(None);
        }
        let detail = damage.unwrap_or_else(|| "the file ends without its footer".into());
        if !self.options.allow_truncated {
            return Err(ReadError::Truncated { path: path.into(), read, last, detail });
        }
        Ok(Some(format!("{path:?} truncated after {read} messages ({last}): {detail}")))
    }

    fn sqlite_file(&mut self, path: &Path) -> Result<(), ReadError> {
        storage::for_each_sqlite_message(path, |topic, data| {
            self.message(&topic.name, &topic.type_name, &topic.serialization_format, data).map(drop)
        })
        .map_err(|e| match e {
            storage::SqliteError::Handler(e) => e,
            other => ReadError::Sqlite(Box::new(other)),
        })
    }
}

/// Reads the bag at `path` (a `.mcap` or `.db3` file of ROS 2 messages, or a rosbag2 folder)
/// into frames; `calib` (from `--calib`) wins over any calibration in the bag.
pub fn read_bag(
    path: &Path,
    options: &ReadOptions,
    calib: Option<StereoCalibration>,
) -> Result<BagInputs, ReadError> {
    let files = storage::bag_files(path)?;
    let t = &options.topics;
    const CAMERA: &[schema::MsgDef] = &[schema::IMAGE, schema::COMPRESSED_IMAGE];
    let mut reader = Reader {
        options,
        expected: [
            (&t.left, CAMERA),
            (&t.right, CAMERA),
            (&t.left_info, &[schema::CAMERA_INFO]),
            (&t.right_info, &[schema::CAMERA_INFO]),
            (&t.lidar, &[schema::POINT_CLOUD2]),
            (&t.tf_static, &[schema::TF_MESSAGE]),
            (&t.calibration, &[schema::CALIBRATION]),
        ],
        collected: Collected::default(),
    };
    let mut truncated = None;
    for file in &files {
        match file.storage {
            Storage::Mcap => truncated = reader.mcap_file(&file.path)?.or(truncated),
            Storage::Sqlite3 => reader.sqlite_file(&file.path)?,
        }
    }
    assemble(reader.collected, options, calib, truncated)
}

fn unusable_kind(e: &Unusable) -> &'static str {
    match e {
        Unusable::Encoding(_) => "unknown encoding",
        Unusable::Layout(_) => "bad layout",
        Unusable::MissingField(..) => "no float32 x/y/z",
    }
}

fn missing(
    topic: &str,
    kind: &'static str,
    flag: &'static str,
    topics: &BTreeMap<String, (String, usize)>,
) -> ReadError {
    let available = if topics.is_empty() {
        "none".to_string()
    } else {
        topics.iter().map(|(t, (ty, n))| format!("{t} ({ty}, {n})")).collect::<Vec<_>>().join(", ")
    };
    ReadError::MissingTopic { topic: topic.into(), kind, flag, available }
}

/// Every camera image rectified with its CameraInfo's maps (one map per camera, built once);
/// an image of another size than its CameraInfo is skipped by name.
fn rectify_images(c: &mut Collected, t: &Topics) -> Result<(), ReadError> {
    for (side, info_topic, image_topic, flag) in
        [(0, &t.left_info, &t.left, "left-info-topic"), (1, &t.right_info, &t.right, "right-info-topic")]
    {
        let info = if side == 0 { &c.left_info } else { &c.right_info };
        let Some(info) = info else {
            return Err(missing(info_topic, "sensor_msgs/msg/CameraInfo", flag, &c.topics));
        };
        let map = RectifyMap::new(info)
            .map_err(|e| ReadError::Calibration(format!("{info_topic} cannot rectify {image_topic}: {e}")))?;
        let images = if side == 0 { &mut c.lefts } else { &mut c.rights };
        let skipped = &mut c.skipped;
        images.retain_mut(|img| {
            if (img.image.width, img.image.height) != (map.width, map.height) {
                skipped.push(Skipped {
                    topic: image_topic.clone(),
                    index: img.index,
                    kind: "not its camera_info's size",
                    reason: format!(
                        "{}x{}, its camera_info ({info_topic}) {}x{}: cannot rectify",
                        img.image.width, img.image.height, map.width, map.height
                    ),
                });
                return false;
            }
            let mut rectified = CameraImage { pixels: Vec::new(), ..img.image.clone_header() };
            map.remap(&img.image, &mut rectified);
            img.image = rectified;
            true
        });
    }
    Ok(())
}

fn assemble(
    mut c: Collected,
    options: &ReadOptions,
    calib: Option<StereoCalibration>,
    truncated: Option<String>,
) -> Result<BagInputs, ReadError> {
    let t = &options.topics;
    let rectify = match options.rectification {
        Rectification::On => true,
        Rectification::Off => false,
        Rectification::Auto => t.left.rsplit('/').next() == Some("image_raw"),
    };
    if rectify {
        rectify_images(&mut c, t)?;
    }
    let present = |topic: &str| c.topics.get(topic).is_some_and(|(_, n)| *n > 0);
    for (topic, kind, flag) in [
        (&t.left, "sensor_msgs/msg/Image", "left-topic"),
        (&t.right, "sensor_msgs/msg/Image", "right-topic"),
        (&t.lidar, "sensor_msgs/msg/PointCloud2", "lidar-topic"),
    ] {
        if !present(topic) {
            return Err(missing(topic, kind, flag, &c.topics));
        }
    }
    let (calibration, source) = match (calib, c.graft_calibration.take()) {
        (Some(file), _) => (file, CalibrationSource::File),
        (None, Some(graft)) if options.graft_calibration => (graft, CalibrationSource::Graft),
        _ => {
            let Some(left) = &c.left_info else {
                return Err(missing(
                    &t.left_info,
                    "sensor_msgs/msg/CameraInfo",
                    "left-info-topic",
                    &c.topics,
                ));
            };
            let Some(right) = &c.right_info else {
                return Err(missing(
                    &t.right_info,
                    "sensor_msgs/msg/CameraInfo",
                    "right-info-topic",
                    &c.topics,
                ));
            };
            if !present(&t.tf_static) {
                return Err(missing(&t.tf_static, "tf2_msgs/msg/TFMessage", "tf-topic", &c.topics));
            }
            let camera_frame = if left.header.frame_id.is_empty() {
                c.lefts.first().map(|l| l.frame_id.clone())
            } else {
                Some(left.header.frame_id.clone())
            };
            let camera_frame = camera_frame.unwrap_or_default();
            let Some(lidar_frame) = c.scans.first().map(|s| s.frame_id.clone()) else {
                return Err(ReadError::Calibration(format!(
                    "no usable scan on {} names the LiDAR's frame for {}",
                    t.lidar, t.tf_static
                )));
            };
            let iso = convert::lookup_transform(&c.transforms, &lidar_frame, &camera_frame)
                .map_err(|e| ReadError::Calibration(format!("{} (from {}): {e}", t.tf_static, t.lidar)))?;
            let cal = convert::calibration_from_ros(left, right, &iso, options.camera_frame)
                .map_err(|e| ReadError::Calibration(format!("{} / {}: {e}", t.left_info, t.right_info)))?;
            (cal, CalibrationSource::Ros)
        }
    };

    // Pair left and right by stamp; each right image is used once.
    let mut rights: Vec<Option<StampedImage>> = c.rights.into_iter().map(Some).collect();
    let mut by_stamp: Vec<(u64, usize)> =
        rights.iter().enumerate().map(|(i, r)| (r.as_ref().map_or(0, |r| r.stamp_ns), i)).collect();
    by_stamp.sort_unstable();
    let mut scans: Vec<(u64, usize)> = c.scans.iter().enumerate().map(|(i, s)| (s.stamp_ns, i)).collect();
    scans.sort_unstable();
    let mut scan_used = vec![false; c.scans.len()];
    let (mut rights_free, mut scans_free) = (FreeSlots::all(by_stamp.len()), FreeSlots::all(scans.len()));
    let mut frames = Vec::with_capacity(c.lefts.len());
    let mut skipped = c.skipped;
    c.lefts.sort_by_key(|l| l.stamp_ns);
    for left in c.lefts {
        let right =
            nearest(&by_stamp, left.stamp_ns, options.pair_tolerance_ns, &mut rights_free).and_then(|k| {
                rights_free.take(k);
                rights[by_stamp[k].1].take()
            });
        let Some(right) = right else {
            skipped.push(Skipped {
                topic: t.left.clone(),
                index: left.index,
                kind: "no right image",
                reason: format!(
                    "no image on {} within {} ms of its stamp",
                    t.right,
                    options.pair_tolerance_ns as f64 / 1e6
                ),
            });
            continue;
        };
        let (l, r) = (&left.image, &right.image);
        if (l.width, l.height) != (r.width, r.height) {
            skipped.push(Skipped {
                topic: t.right.clone(),
                index: right.index,
                kind: "mismatched sizes",
                reason: format!(
                    "{}x{} but its left image ({} #{}) is {}x{}",
                    r.width, r.height, t.left, left.index, l.width, l.height
                ),
            });
            continue;
        }
        // A scan may serve several frames (shared, not copied): none is taken.
        let lidar = nearest(&scans, left.stamp_ns, options.lidar_tolerance_ns, &mut scans_free).map(|k| {
            let i = scans[k].1;
            scan_used[i] = true;
            Arc::clone(&c.scans[i])
        });
        frames.push(InputFrame { left, right, lidar });
    }
    for right in rights.into_iter().flatten() {
        skipped.push(Skipped {
            topic: t.right.clone(),
            index: right.index,
            kind: "no left image",
            reason: format!(
                "no image on {} within {} ms of its stamp",
                t.left,
                options.pair_tolerance_ns as f64 / 1e6
            ),
        });
    }
    for (scan, used) in c.scans.iter().zip(scan_used) {
        if !used {
            skipped.push(Skipped {
                topic: t.lidar.clone(),
                index: scan.index,
                kind: "no image pair near it",
                reason: format!(
                    "no image pair within {} ms of its stamp",
                    options.lidar_tolerance_ns as f64 / 1e6
                ),
            });
        }
    }
    Ok(BagInputs { frames, calibration, calibration_source: source, skipped, topics: c.topics, truncated })
}

/// Position (in the sorted `(stamp, index)` list) of the free entry nearest `stamp` within
/// `tolerance`; on a tie the later stamp. Stamps grow away from `stamp` in each direction, so
/// the first free entry each way is that way's best: two look-ups, however many entries share
/// a stamp or have been taken.
fn nearest(sorted: &[(u64, usize)], stamp: u64, tolerance: u64, free: &mut FreeSlots) -> Option<usize> {
    let at = sorted.partition_point(|&(s, _)| s < stamp);
    let diff = |k: usize| sorted[k].0.abs_diff(stamp);
    let after = free.first_at_or_after(at).filter(|&k| diff(k) <= tolerance);
    let before = at.checked_sub(1).and_then(|k| free.last_at_or_before(k)).filter(|&k| diff(k) <= tolerance);
    match (after, before) {
        (Some(a), Some(b)) => Some(if diff(a) <= diff(b) { a } else { b }),
        (a, b) => a.or(b),
    }
}

/// Which positions of a list are still free, with the nearest free one either way found in
/// near-constant amortised time (two disjoint-set forests with path compression).
struct FreeSlots {
    /// `next[k]` leads to the first free position `>= k` (`len`: none).
    next: Vec<usize>,
    /// `prev[k + 1]` leads to 1 + the last free position `<= k` (0: none).
    prev: Vec<usize>,
}

impl FreeSlots {
    fn all(len: usize) -> Self {
        Self { next: (0..=len).collect(), prev: (0..=len).collect() }
    }

    fn take(&mut self, k: usize) {
        self.next[k] = k + 1;
        self.prev[k + 1] = k;
    }

    fn first_at_or_after(&mut self, k: usize) -> Option<usize> {
        let root = Self::root(&mut self.next, k);
        (root < self.next.len() - 1).then_some(root)
    }

    fn last_at_or_before(&mut self, k: usize) -> Option<usize> {
        Self::root(&mut self.prev, k + 1).checked_sub(1)
    }

    fn root(parent: &mut [usize], k: usize) -> usize {
        let mut root = k;
        while parent[root] != root {
            root = parent[root];
        }
        let mut at = k;
        while parent[at] != root {
            (at, parent[at]) = (parent[at], root);
        }
        root
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nearest_free_entry_wins_and_a_taken_one_is_passed_over() {
        let sorted = [(10, 0), (20, 1), (20, 2), (30, 3)];
        let mut free = FreeSlots::all(sorted.len());
        assert_eq!(
            nearest(&sorted, 21, 5, &mut free),
            Some(2),
            "of two on one stamp, the nearer in the list"
        );
        free.take(2);
        assert_eq!(nearest(&sorted, 21, 5, &mut free), Some(1));
        free.take(1);
        assert_eq!(nearest(&sorted, 21, 5, &mut free), None, "10 and 30 are beyond the tolerance");
        assert_eq!(nearest(&sorted, 21, 9, &mut free), Some(3), "30 is nearer than 10");
        assert_eq!(nearest(&sorted, 20, 10, &mut free), Some(3), "a tie goes to the later stamp");
        free.take(3);
        assert_eq!(nearest(&sorted, 20, 10, &mut free), Some(0));
        free.take(0);
        assert_eq!(nearest(&sorted, 20, u64::MAX, &mut free), None);
        assert_eq!(nearest(&[], 20, u64::MAX, &mut FreeSlots::all(0)), None);
    }

    #[test]
    fn sixty_thousand_images_on_one_stamp_pair_one_to_one() {
        let n = 60_000;
        let sorted: Vec<(u64, usize)> = (0..n).map(|i| (7, i)).collect();
        let mut free = FreeSlots::all(n);
        let mut paired = vec![false; n];
        for _ in 0..n {
            let k = nearest(&sorted, 7, 0, &mut free).expect("a free entry is left");
            free.take(k);
            assert!(!std::mem::replace(&mut paired[sorted[k].1], true), "entry {k} paired twice");
        }
        assert_eq!(nearest(&sorted, 7, 0, &mut free), None);
    }
}
