//! Between graft's wire types and ROS 2 messages.

use crate::msg::{
    Calibration, CameraInfo, CompressedImage, DisparityImage, Header, Image, PointCloud2, PointField,
    Quaternion, RegionOfInterest, Status, Time, Transform, TransformStamped, Vector3,
};
use graft_client::schemas::{
    DisparityHeader, Guidance, LidarPoint, PixelEncoding, Registration, RegistrationVerdict,
    StereoCalibration,
};
use nalgebra::{Isometry3, Matrix3, Matrix3x4, Matrix4, Translation3, UnitQuaternion};
use std::collections::HashMap;

/// The ROS `encoding` string of a graft pixel encoding.
pub fn encoding_name(encoding: PixelEncoding) -> &'static str {
    match encoding {
        PixelEncoding::Rgb8 => "rgb8",
        PixelEncoding::Bgr8 => "bgr8",
        PixelEncoding::Mono8 => "mono8",
    }
}

/// The graft pixel encoding of a ROS `encoding` string (the three graftd takes).
pub fn encoding_from_name(name: &str) -> Option<PixelEncoding> {
    match name {
        "rgb8" => Some(PixelEncoding::Rgb8),
        "bgr8" => Some(PixelEncoding::Bgr8),
        "mono8" => Some(PixelEncoding::Mono8),
        _ => None,
    }
}

/// A tightly packed camera image, ready for graftd.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraImage {
    /// Pixel encoding: rgb8, bgr8 or mono8.
    pub encoding: PixelEncoding,
    /// Columns, in pixels.
    pub width: u32,
    /// Rows, in pixels.
    pub height: u32,
    /// The pixels, row after row with no padding: `width * height * channels` bytes.
    pub pixels: Vec<u8>,
}

impl CameraImage {
    /// The same encoding and size, no pixels.
    pub fn clone_header(&self) -> Self {
        Self { encoding: self.encoding, width: self.width, height: self.height, pixels: Vec::new() }
    }
}

/// Why a message cannot be used (the caller adds the topic and message index).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum Unusable {
    /// An Image encoding graftd does not take, or a compressed format that is not 8-bit JPEG
    /// or PNG; carries the encoding or format.
    #[error("encoding `{0}` is not one graftd takes (rgb8, bgr8, mono8)")]
    Encoding(String),
    /// Sizes, `step` or the data length do not fit together, or a compressed image does not
    /// decode; carries why.
    #[error("{0}")]
    Layout(String),
    /// A PointCloud2 has no float32 field of this name; carries the name and the fields it has.
    #[error("PointCloud2 without float32 `{0}` (fields: {1})")]
    MissingField(&'static str, String),
}

/// Checks an Image and packs its rows (drops any row padding of `step`).
pub fn camera_image(img: &Image) -> Result<CameraImage, Unusable> {
    let encoding =
        encoding_from_name(&img.encoding).ok_or_else(|| Unusable::Encoding(img.encoding.clone()))?;
    let row = img.width as usize * encoding.bytes_per_pixel() as usize;
    let step = img.step as usize;
    if img.width == 0 || img.height == 0 {
        return Err(Unusable::Layout(format!("empty image {}x{}", img.width, img.height)));
    }
    if step < row {
        return Err(Unusable::Layout(format!("step {step} is less than a row of {row} bytes")));
    }
    // Checked: the fields are the sender's (u32 x u32 plus a row can pass usize).
    let needed = step.checked_mul(img.height as usize - 1).and_then(|rows| rows.checked_add(row));
    let Some(needed) = needed else {
        return Err(Unusable::Layout(format!(
            "{}x{} with step {step} overflows a size",
            img.width, img.height
        )));
    };
    if img.data.len() < needed {
        return Err(Unusable::Layout(format!(
            "{}x{} {} needs {needed} bytes, the message has {}",
            img.width,
            img.height,
            img.encoding,
            img.data.len()
        )));
    }
    let pixels = if step == row {
        img.data[..row * img.height as usize].to_vec()
    } else {
        img.data.chunks(step).take(img.height as usize).flat_map(|r| &r[..row]).copied().collect()
    };
    Ok(CameraImage { encoding, width: img.width, height: img.height, pixels })
}

/// The largest side and pixel memory a compressed image may decode to: far above graft's
/// limits (2048 x 1024), so that a real camera always fits and a decompression bomb never does.
pub const MAX_DECODED_SIDE: u32 = 16_384;
/// The most memory, in bytes, one compressed image may decode into (512 MiB).
pub const MAX_DECODED_BYTES: u64 = 256 << 20;

/// Decodes a `sensor_msgs/CompressedImage` (jpeg or png, 8 bits per channel) into rgb8, or
/// mono8 for a grey image. The codec comes from `format`; colours come out as the file holds
/// them (image_transport's encoders write true colours whatever the source encoding).
pub fn compressed_image(img: &CompressedImage) -> Result<CameraImage, Unusable> {
    let format = img.format.to_ascii_lowercase();
    let codec = if format.contains("jpeg") || format.contains("jpg") {
        image::ImageFormat::Jpeg
    } else if format.contains("png") {
        image::ImageFormat::Png
    } else {
        return Err(Unusable::Encoding(img.format.clone()));
    };
    let mut reader = image::ImageReader::with_format(std::io::Cursor::new(&img.data), codec);
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(MAX_DECODED_SIDE);
    limits.max_image_height = Some(MAX_DECODED_SIDE);
    limits.max_alloc = Some(MAX_DECODED_BYTES);
    reader.limits(limits);
    let decoded =
        reader.decode().map_err(|e| Unusable::Layout(format!("{codec:?} image does not decode: {e}")))?;
    let color = decoded.color();
    if color.bytes_per_pixel() / color.channel_count() != 1 {
        return Err(Unusable::Encoding(format!("{} ({color:?}: not 8 bits per channel)", img.format)));
    }
    let (width, height) = (decoded.width(), decoded.height());
    if width == 0 || height == 0 {
        return Err(Unusable::Layout(format!("empty image {width}x{height}")));
    }
    let (encoding, pixels) = if color.has_color() {
        (PixelEncoding::Rgb8, decoded.into_rgb8().into_raw())
    } else {
        (PixelEncoding::Mono8, decoded.into_luma8().into_raw())
    };
    Ok(CameraImage { encoding, width, height, pixels })
}

/// A ROS Image of tightly packed pixels.
pub fn ros_image(header: Header, encoding: PixelEncoding, width: u32, height: u32, pixels: &[u8]) -> Image {
    Image {
        header,
        height,
        width,
        encoding: encoding_name(encoding).into(),
        is_bigendian: 0,
        step: width * encoding.bytes_per_pixel(),
        data: pixels.to_vec(),
    }
}

/// The points of a PointCloud2: float32 `x`, `y`, `z` (required) and `intensity` (float32,
/// optional, else 0); other fields are ignored. Points with a non-finite coordinate (the
/// holes of an organised cloud) are left out and counted in the second value.
pub fn lidar_points(cloud: &PointCloud2) -> Result<(Vec<LidarPoint>, usize), Unusable> {
    let names = || cloud.fields.iter().map(|f| f.name.as_str()).collect::<Vec<_>>().join(", ");
    let float_field = |name: &'static str| {
        cloud.fields.iter().find(|f| f.name == name && f.datatype == PointField::FLOAT32 && f.count >= 1)
    };
    let offset = |name: &'static str| {
        float_field(name).map(|f| f.offset as usize).ok_or_else(|| Unusable::MissingField(name, names()))
    };
    let (ox, oy, oz) = (offset("x")?, offset("y")?, offset("z")?);
    let oi = float_field("intensity").map(|f| f.offset as usize);
    let step = cloud.point_step as usize;
    let max_end = [ox, oy, oz, oi.unwrap_or(0)].into_iter().max().unwrap_or(0) + 4;
    if step < max_end {
        return Err(Unusable::Layout(format!(
            "point_step {step} is shorter than its fields ({max_end} bytes)"
        )));
    }
    let (width, height) = (cloud.width as usize, cloud.height as usize);
    // Every size in checked arithmetic: the fields are the sender's, and a product that wraps
    // would pass the length check and then index (or allocate) far beyond the message.
    let overflow = || Unusable::Layout(format!("{width}x{height} points of {step} bytes overflow a size"));
    let packed_row = step.checked_mul(width).ok_or_else(overflow)?;
    let row_step = if cloud.row_step == 0 { packed_row } else { cloud.row_step as usize };
    if row_step < packed_row {
        return Err(Unusable::Layout(format!(
            "row_step {row_step} is less than {width} points of {step} bytes"
        )));
    }
    let needed = if height == 0 || width == 0 {
        0
    } else {
        row_step.checked_mul(height - 1).and_then(|rows| rows.checked_add(packed_row)).ok_or_else(overflow)?
    };
    if cloud.data.len() < needed {
        return Err(Unusable::Layout(format!(
            "{width}x{height} points of {step} bytes need {needed} bytes, the message has {}",
            cloud.data.len()
        )));
    }
    let big = cloud.is_bigendian;
    let read = |at: usize| {
        let b: [u8; 4] = cloud.data[at..at + 4].try_into().expect("4 bytes, bounds checked above");
        if big {
            f32::from_be_bytes(b)
        } else {
            f32::from_le_bytes(b)
        }
    };
    // At most `data.len() / point_step` points (checked above): bounded by the message.
    let mut points = Vec::with_capacity(width * height);
    let mut non_finite = 0;
    for r in 0..height {
        for c in 0..width {
            let base = r * row_step + c * step;
            let p = LidarPoint {
                x: read(base + ox),
                y: read(base + oy),
                z: read(base + oz),
                intensity: oi.map(|o| read(base + o)).unwrap_or(0.0),
            };
            if p.x.is_finite() && p.y.is_finite() && p.z.is_finite() {
                points.push(p);
            } else {
                non_finite += 1;
            }
        }
    }
    Ok((points, non_finite))
}

/// A PointCloud2 of graft LiDAR points: float32 x, y, z, intensity (16 bytes a point, the
/// layout of `LidarPoint`), one row.
pub fn lidar_cloud(header: Header, points: &[LidarPoint]) -> PointCloud2 {
    let mut data = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in [p.x, p.y, p.z, p.intensity] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    PointCloud2 {
        header,
        height: 1,
        width: points.len() as u32,
        fields: vec![
            PointField::float32("x", 0),
            PointField::float32("y", 4),
            PointField::float32("z", 8),
            PointField::float32("intensity", 12),
        ],
        is_bigendian: false,
        point_step: 16,
        row_step: 16 * points.len() as u32,
        data,
        is_dense: points.iter().all(LidarPoint::is_finite),
    }
}

fn row_major_3x4(m: &Matrix3x4<f64>) -> [f64; 12] {
    std::array::from_fn(|i| m[(i / 4, i % 4)])
}

fn row_major_3x3(m: &Matrix3<f64>) -> [f64; 9] {
    std::array::from_fn(|i| m[(i / 3, i % 3)])
}

/// graft's exact calibration message.
pub fn calibration_msg(header: Header, calib: &StereoCalibration) -> Calibration {
    Calibration {
        header,
        p_left: row_major_3x4(&calib.p_left),
        p_right: row_major_3x4(&calib.p_right),
        r0_rect: row_major_3x3(&calib.r0_rect),
        velo_to_cam: row_major_3x4(&calib.velo_to_cam),
    }
}

/// The calibration of graft's calibration message.
pub fn calibration_from_msg(msg: &Calibration) -> StereoCalibration {
    StereoCalibration {
        p_left: Matrix3x4::from_row_slice(&msg.p_left),
        p_right: Matrix3x4::from_row_slice(&msg.p_right),
        r0_rect: Matrix3::from_row_slice(&msg.r0_rect),
        velo_to_cam: Matrix3x4::from_row_slice(&msg.velo_to_cam),
    }
}

/// Standard CameraInfo messages for both cameras: rectified images (no distortion), `P` the
/// projections, `R` KITTI's `R0_rect` (the rotation from the camera frame, the frame of the
/// LiDAR transform, into the rectified frame), `K` the left 3x3 of `P`.
pub fn camera_infos(
    left: Header,
    right: Header,
    calib: &StereoCalibration,
    width: u32,
    height: u32,
) -> (CameraInfo, CameraInfo) {
    let info = |header: Header, p: &Matrix3x4<f64>| CameraInfo {
        header,
        height,
        width,
        distortion_model: "plumb_bob".into(),
        d: vec![0.0; 5],
        k: row_major_3x3(&p.fixed_view::<3, 3>(0, 0).into_owned()),
        r: row_major_3x3(&calib.r0_rect),
        p: row_major_3x4(p),
        binning_x: 0,
        binning_y: 0,
        roi: RegionOfInterest::default(),
    };
    (info(left, &calib.p_left), info(right, &calib.p_right))
}

/// The LiDAR → camera transform as a `/tf_static` entry: the pose of the LiDAR frame in the
/// camera frame (the nearest rigid motion to KITTI's `Tr_velo_to_cam`).
pub fn lidar_transform(header: Header, lidar_frame: &str, calib: &StereoCalibration) -> TransformStamped {
    let rotation = calib.velo_to_cam.fixed_view::<3, 3>(0, 0).into_owned();
    let q = UnitQuaternion::from_matrix(&rotation);
    let t = calib.velo_to_cam.column(3);
    TransformStamped {
        header,
        child_frame_id: lidar_frame.into(),
        transform: Transform {
            translation: Vector3 { x: t[0], y: t[1], z: t[2] },
            rotation: Quaternion { x: q.i, y: q.j, z: q.k, w: q.w },
        },
    }
}

/// Why the calibration cannot be built from the ROS messages.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CalibrationError {
    /// No chain of static transforms links the two frames.
    #[error("no chain of /tf_static transforms links `{from}` to `{to}` (transforms: {known})")]
    NoTransform {
        /// The frame looked up from (leading `/` dropped).
        from: String,
        /// The frame looked up to (leading `/` dropped).
        to: String,
        /// The transforms there are, as `parent -> child` (the first 16, then a count).
        known: String,
    },
    /// A transform on the chain has a non-finite entry or a zero quaternion.
    #[error("the /tf_static transform {parent} -> {child} is not a rigid transform (a non-finite entry or a zero quaternion)")]
    BadTransform {
        /// The transform's `header.frame_id`.
        parent: String,
        /// The transform's `child_frame_id`.
        child: String,
    },
    /// The calibration built from CameraInfo and the transform fails graft's checks; carries why.
    #[error("{0}")]
    Invalid(String),
}

/// The transform as an isometry; `None` when an entry is not finite or the rotation's
/// quaternion has no length (it cannot be normalised).
fn isometry(t: &Transform) -> Option<Isometry3<f64>> {
    let (v, r) = (&t.translation, &t.rotation);
    let q = nalgebra::Quaternion::new(r.w, r.x, r.y, r.z);
    let finite = [v.x, v.y, v.z, r.w, r.x, r.y, r.z].iter().all(|c| c.is_finite());
    if !finite || q.norm() < 1e-9 {
        return None;
    }
    Some(Isometry3::from_parts(Translation3::new(v.x, v.y, v.z), UnitQuaternion::from_quaternion(q)))
}

/// The transform mapping points of frame `from` into frame `to`, chained through the static
/// transforms (either direction of each), breadth first over a map of each frame's links:
/// linear in the number of transforms, however long the chain.
pub fn lookup_transform(
    transforms: &[TransformStamped],
    from: &str,
    to: &str,
) -> Result<Isometry3<f64>, CalibrationError> {
    let name = |frame: &str| frame.trim_start_matches('/').to_string();
    // Each frame's links: (the other frame, the transform, whether it maps the other frame's
    // points into this one, i.e. this frame is the parent).
    let mut links: HashMap<String, Vec<(String, usize, bool)>> = HashMap::new();
    for (i, t) in transforms.iter().enumerate() {
        let (parent, child) = (name(&t.header.frame_id), name(&t.child_frame_id));
        links.entry(child.clone()).or_default().push((parent.clone(), i, false));
        links.entry(parent).or_default().push((child, i, true));
    }
    let (from, to) = (name(from), name(to));
    // Each reached frame: the transform from `from` into it.
    let mut reached: HashMap<String, Isometry3<f64>> = HashMap::from([(from.clone(), Isometry3::identity())]);
    let mut queue = std::collections::VecDeque::from([from.clone()]);
    while let Some(frame) = queue.pop_front() {
        let to_frame = reached[&frame];
        if frame == to {
            return Ok(to_frame);
        }
        for (other, i, frame_is_parent) in links.get(&frame).into_iter().flatten() {
            if reached.contains_key(other) {
                continue;
            }
            let t = &transforms[*i];
            // parent_T_child maps child points into the parent.
            let parent_t_child = isometry(&t.transform).ok_or_else(|| CalibrationError::BadTransform {
                parent: t.header.frame_id.clone(),
                child: t.child_frame_id.clone(),
            })?;
            let iso = if *frame_is_parent {
                parent_t_child.inverse() * to_frame
            } else {
                parent_t_child * to_frame
            };
            reached.insert(other.clone(), iso);
            queue.push_back(other.clone());
        }
    }
    const LISTED: usize = 16;
    let mut known = transforms
        .iter()
        .take(LISTED)
        .map(|t| format!("{} -> {}", t.header.frame_id, t.child_frame_id))
        .collect::<Vec<_>>()
        .join(", ");
    if transforms.len() > LISTED {
        known += &format!(" and {} more", transforms.len() - LISTED);
    }
    Err(CalibrationError::NoTransform { from, to, known })
}

/// What the LiDAR → camera transform on `/tf_static` reaches, and so what CameraInfo's `R`
/// and the left `P`'s offset still have to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum CameraFrame {
    /// The ROS convention: tf gives the camera's optical frame, `R` rotates it into the
    /// rectified frame and `P` projects that; the left camera's `Tx` is 0 (or the offset
    /// from the reference camera the transform is given to, as in KITTI).
    #[default]
    Optical,
    /// tf already gives the left camera's rectified frame (its rotation and its offset from a
    /// reference camera included), as some KITTI converters write it: `R` and the left `P`'s
    /// offset are not applied again (the right `P` keeps its offset from the left).
    Rectified,
}

/// The stereo calibration from both CameraInfos (`P`, and the left `R` as the rectifying
/// rotation) and the LiDAR → left camera transform, read in the `frame` convention.
pub fn calibration_from_ros(
    left: &CameraInfo,
    right: &CameraInfo,
    lidar_to_camera: &Isometry3<f64>,
    frame: CameraFrame,
) -> Result<StereoCalibration, CalibrationError> {
    let m: Matrix4<f64> = lidar_to_camera.to_homogeneous();
    let r =
        if left.r.iter().all(|&v| v == 0.0) { Matrix3::identity() } else { Matrix3::from_row_slice(&left.r) };
    let mut calib = StereoCalibration {
        p_left: Matrix3x4::from_row_slice(&left.p),
        p_right: Matrix3x4::from_row_slice(&right.p),
        r0_rect: r,
        velo_to_cam: m.fixed_view::<3, 4>(0, 0).into_owned(),
    };
    if frame == CameraFrame::Rectified {
        calib.r0_rect = Matrix3::identity();
        let left_offset = calib.p_left.column(3).into_owned();
        calib.p_left.set_column(3, &nalgebra::Vector3::zeros());
        let right_offset = calib.p_right.column(3) - left_offset;
        calib.p_right.set_column(3, &right_offset);
    }
    calib.check().map_err(|e| {
        CalibrationError::Invalid(format!(
            "the calibration from camera_info (P, R) and the LiDAR transform: {e}"
        ))
    })?;
    Ok(calib)
}

/// graftd's result as a `stereo_msgs/DisparityImage` (`image` 32FC1, little endian).
pub fn disparity_image(header: Header, h: &DisparityHeader, disparity: &[f32]) -> DisparityImage {
    let w = &h.valid_window;
    DisparityImage {
        header: header.clone(),
        image: float_image(header, h, disparity.iter().copied()),
        f: h.focal_px,
        t: h.baseline_m,
        valid_window: RegionOfInterest {
            x_offset: w.x_offset,
            y_offset: w.y_offset,
            height: w.height,
            width: w.width,
            do_rectify: false,
        },
        min_disparity: h.min_disparity,
        max_disparity: h.max_disparity,
        delta_d: h.delta_d,
    }
}

/// A 32FC1 `sensor_msgs/Image` of one float per pixel (row-major, `h`'s size).
fn float_image(header: Header, h: &DisparityHeader, values: impl Iterator<Item = f32>) -> Image {
    let mut data = Vec::with_capacity(h.width as usize * h.height as usize * 4);
    for v in values {
        data.extend_from_slice(&v.to_le_bytes());
    }
    Image {
        header,
        height: h.height,
        width: h.width,
        encoding: "32FC1".into(),
        is_bigendian: 0,
        step: h.width * 4,
        data,
    }
}

/// The result's depth as REP 118 has it: 32FC1 in metres (`f·T/d`), NaN where the disparity
/// is invalid (≤ 0 or not finite) or the rig has no focal length or baseline.
pub fn depth_image(header: Header, h: &DisparityHeader, disparity: &[f32]) -> Image {
    let fb = h.focal_px * h.baseline_m;
    let known = fb.is_finite() && fb > 0.0;
    float_image(
        header,
        h,
        disparity.iter().map(|&d| if known && d > 0.0 && d.is_finite() { fb / d } else { f32::NAN }),
    )
}

/// The result's confidence as a 32FC1 image: P(|error| <= 1 px) per pixel.
pub fn confidence_image(header: Header, h: &DisparityHeader, confidence: &[f32]) -> Image {
    float_image(header, h, confidence.iter().copied())
}

/// What to tell a user of a misregistered LiDAR (graftd's registration check), if it is:
/// both scores and what to try.
pub fn registration_warning(r: &Registration) -> Option<String> {
    let (score, other) = (r.score, r.alternative_score);
    match r.verdict()? {
        RegistrationVerdict::RectifiedFrameBetter => Some(format!(
            "the LiDAR agrees better with the images when tf is read as reaching the camera's rectified \
             frame ({other:.2} vs {score:.2} as read): pass --camera-frame rectified"
        )),
        RegistrationVerdict::ShiftBetter => Some(format!(
            "the LiDAR lands about ({}, {}) px from where the images put it ({other:.2} moved vs {score:.2} \
             as given): check the LiDAR-camera extrinsic",
            r.shift_x_px, r.shift_y_px
        )),
        RegistrationVerdict::Poor => Some(format!(
            "the LiDAR agrees poorly with the images (score {score:.2}, about 0.23 by chance): check the calibration"
        )),
        _ => None,
    }
}

/// graftd's result header as graft's Status message.
pub fn status(header: Header, h: &DisparityHeader, latency_us: u32) -> Status {
    let t = &h.timings;
    Status {
        header,
        frame_id: h.frame_id,
        iterations: h.iterations,
        status_bits: h.status.bits,
        status_flags: h.status.names().map(str::to_string).collect(),
        deadline_held: h.deadline_held(),
        guidance: h.guidance().map(Guidance::name).unwrap_or("unknown").into(),
        lidar_points_used: h.lidar_points_used,
        preprocess_us: t.preprocess_us,
        projection_us: t.projection_us,
        prefill_us: t.prefill_us,
        encoder_us: t.encoder_us,
        iterations_us: t.iterations_us,
        upsample_us: t.upsample_us,
        publish_us: t.publish_us,
        total_us: t.total_us,
        latency_us,
        registration: h.registration.verdict().map_or("unknown", |v| v.name()).into(),
        registration_score: h.registration.score,
        registration_alternative_score: h.registration.alternative_score,
        registration_shift_x_px: h.registration.shift_x_px,
        registration_shift_y_px: h.registration.shift_y_px,
    }
}

/// The dense result back-projected into the left camera frame (every `stride`-th pixel of
/// every `stride`-th row with a valid disparity): float32 x, y, z.
pub fn disparity_points(
    header: Header,
    h: &DisparityHeader,
    disparity: &[f32],
    calib: &StereoCalibration,
    stride: u32,
) -> PointCloud2 {
    disparity_points_with(header, h, disparity, calib, &PointExtras { stride, left: None, confidence: None })
}

/// What [`disparity_points_with`] adds to each point beside x, y, z.
#[derive(Debug, Clone, Copy)]
pub struct PointExtras<'a> {
    /// Every `stride`-th pixel of every `stride`-th row.
    pub stride: u32,
    /// The frame's left image (of the disparity's size; another size gives no colour): a
    /// float32 `rgb` field, the bits `0x00RRGGBB` as PCL and RViz read them.
    pub left: Option<&'a CameraImage>,
    /// The result's confidence (of the disparity's size): a float32 `confidence` field.
    pub confidence: Option<&'a [f32]>,
}

/// [`disparity_points`] with the fields `extras` asks for after x, y, z.
pub fn disparity_points_with(
    header: Header,
    h: &DisparityHeader,
    disparity: &[f32],
    calib: &StereoCalibration,
    extras: &PointExtras<'_>,
) -> PointCloud2 {
    let confidence = extras.confidence.filter(|c| c.len() == disparity.len());
    let left = extras.left.filter(|l| (l.width, l.height) == (h.width, h.height));
    let colour = |i: usize| -> f32 {
        let Some(l) = left else { return 0.0 };
        let bpp = l.encoding.bytes_per_pixel() as usize;
        let p = &l.pixels[i * bpp..(i + 1) * bpp];
        let (r, g, b) = match l.encoding {
            PixelEncoding::Rgb8 => (p[0], p[1], p[2]),
            PixelEncoding::Bgr8 => (p[2], p[1], p[0]),
            PixelEncoding::Mono8 => (p[0], p[0], p[0]),
        };
        f32::from_bits(u32::from(r) << 16 | u32::from(g) << 8 | u32::from(b))
    };
    let stride = extras.stride.max(1) as usize;
    let (f, fy) = (calib.p_left[(0, 0)], calib.p_left[(1, 1)]);
    let (cx, cy) = calib.principal_point();
    let fb = f64::from(h.focal_px) * f64::from(h.baseline_m);
    let (w, hgt) = (h.width as usize, h.height as usize);
    let mut data = Vec::new();
    let mut count = 0u32;
    for v in (0..hgt).step_by(stride) {
        for u in (0..w).step_by(stride) {
            let d = f64::from(disparity[v * w + u]);
            if !(d > 0.0 && d.is_finite()) {
                continue;
            }
            let z = fb / d;
            let x = (u as f64 - cx) * z / f;
            let y = (v as f64 - cy) * z / fy;
            for c in [x, y, z] {
                data.extend_from_slice(&(c as f32).to_le_bytes());
            }
            if left.is_some() {
                data.extend_from_slice(&colour(v * w + u).to_le_bytes());
            }
            if let Some(c) = confidence {
                data.extend_from_slice(&c[v * w + u].to_le_bytes());
            }
            count += 1;
        }
    }
    let mut fields =
        vec![PointField::float32("x", 0), PointField::float32("y", 4), PointField::float32("z", 8)];
    if left.is_some() {
        fields.push(PointField::float32("rgb", 4 * fields.len() as u32));
    }
    if confidence.is_some() {
        fields.push(PointField::float32("confidence", 4 * fields.len() as u32));
    }
    let point_step = 4 * fields.len() as u32;
    PointCloud2 {
        header,
        height: 1,
        width: count,
        fields,
        is_bigendian: false,
        point_step,
        row_step: point_step * count,
        data,
        is_dense: true,
    }
}

/// A header stamped `stamp_ns` in frame `frame_id`.
pub fn header(stamp_ns: u64, frame_id: &str) -> Header {
    Header { stamp: Time::from_ns(stamp_ns), frame_id: frame_id.into() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coloured_points_carry_the_left_pixels_rgb_bits_and_the_confidence() {
        let calib = StereoCalibration::kitti_default();
        let h = DisparityHeader {
            width: 2,
            height: 1,
            focal_px: calib.focal_px() as f32,
            baseline_m: calib.baseline_m() as f32,
            ..Default::default()
        };
        let left = CameraImage {
            encoding: PixelEncoding::Bgr8,
            width: 2,
            height: 1,
            pixels: vec![1, 2, 3, 4, 5, 6],
        };
        let confidence = [0.75, 0.0];
        let extras = PointExtras { stride: 1, left: Some(&left), confidence: Some(&confidence) };
        let cloud = disparity_points_with(header(0, "c"), &h, &[10.0, 0.0], &calib, &extras);
        assert_eq!(
            (cloud.width, cloud.point_step, cloud.fields.len()),
            (1, 20, 5),
            "the invalid pixel has no point"
        );
        let rgb = u32::from_le_bytes(cloud.data[12..16].try_into().unwrap());
        assert_eq!(rgb, 0x03_02_01, "bgr8 (1, 2, 3) is red 3, green 2, blue 1");
        assert_eq!(f32::from_le_bytes(cloud.data[16..20].try_into().unwrap()), 0.75);
        assert_eq!((cloud.fields[3].name.as_str(), cloud.fields[4].offset), ("rgb", 16));
        // None of them: x, y, z only.
        let plain = disparity_points(header(0, "c"), &h, &[10.0, 0.0], &calib, 1);
        assert_eq!((plain.point_step, plain.fields.len()), (12, 3));
    }

    #[test]
    fn transforms_chain_through_a_common_parent_in_either_direction() {
        let kitti = StereoCalibration::kitti_default();
        let base = |child: &str, x: f64| TransformStamped {
            header: header(0, "base_link"),
            child_frame_id: child.into(),
            transform: Transform {
                translation: Vector3 { x, y: 0.0, z: 0.0 },
                rotation: Quaternion { w: 1.0, ..Default::default() },
            },
        };
        let tfs = vec![base("lidar", 1.0), base("camera", 3.0)];
        let iso = lookup_transform(&tfs, "lidar", "camera").unwrap();
        let p = iso * nalgebra::Point3::new(0.0, 0.0, 0.0);
        assert!((p.x - -2.0).abs() < 1e-12, "{p}");
        assert!(lookup_transform(&tfs, "lidar", "nowhere").is_err());
        // The KITTI transform survives the trip through a quaternion (nearly: Tr is rounded).
        let t = lidar_transform(header(0, "camera"), "velodyne", &kitti);
        let back = lookup_transform(&[t], "velodyne", "camera").unwrap().to_homogeneous();
        let diff = (back.fixed_view::<3, 4>(0, 0) - kitti.velo_to_cam).abs().max();
        assert!(diff < 1e-4, "{diff}");
    }

    #[test]
    fn clouds_with_extra_fields_and_padding_read_back() {
        let pts = [LidarPoint { x: 1.0, y: 2.0, z: 3.0, intensity: 0.5 }];
        let mut cloud = lidar_cloud(Header::default(), &pts);
        assert_eq!(lidar_points(&cloud).unwrap(), (pts.to_vec(), 0));
        cloud.fields.retain(|f| f.name != "z");
        assert!(matches!(lidar_points(&cloud), Err(Unusable::MissingField("z", _))));
    }

    #[test]
    fn cloud_sizes_that_overflow_are_unusable_not_a_panic_or_a_huge_allocation() {
        let pts = [LidarPoint { x: 1.0, y: 2.0, z: 3.0, intensity: 0.5 }; 4];
        let good = lidar_cloud(Header::default(), &pts);
        for (width, height, row_step) in
            [(1 << 30, 1 << 30, 0), (u32::MAX, u32::MAX, 0), (u32::MAX, 2, u32::MAX)]
        {
            let cloud = PointCloud2 { width, height, row_step, ..good.clone() };
            match lidar_points(&cloud) {
                Err(Unusable::Layout(why)) => {
                    assert!(["overflow", "less than", "need"].iter().any(|w| why.contains(w)), "{why}")
                }
                other => panic!("{width}x{height}, row_step {row_step}: {other:?}"),
            }
        }
    }

    #[test]
    fn a_sixty_thousand_link_tf_chain_is_walked_once() {
        let link = |i: usize| TransformStamped {
            header: header(0, &format!("f{i}")),
            child_frame_id: format!("f{}", i + 1),
            transform: Transform {
                translation: Vector3 { x: 0.001, y: 0.0, z: 0.0 },
                rotation: Quaternion { w: 1.0, ..Default::default() },
            },
        };
        let n = 60_000;
        let mut tfs: Vec<_> = (0..n).map(link).collect();
        tfs.reverse();
        let iso = lookup_transform(&tfs, &format!("f{n}"), "f0").unwrap();
        let p = iso * nalgebra::Point3::origin();
        assert!((p.x - 60.0).abs() < 1e-6, "{p}");
        let missing = lookup_transform(&tfs, "f0", "nowhere").unwrap_err().to_string();
        assert!(missing.contains("and 59984 more"), "the list of transforms is cut short: {}", missing.len());
    }

    #[test]
    fn a_bad_tf_is_blamed_on_the_tf_not_on_camera_info() {
        let mut t = lidar_transform(header(0, "camera"), "velodyne", &StereoCalibration::kitti_default());
        t.transform.rotation = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 };
        let e = lookup_transform(&[t.clone()], "velodyne", "camera").unwrap_err();
        assert_eq!(e, CalibrationError::BadTransform { parent: "camera".into(), child: "velodyne".into() });
        t.transform.translation.x = f64::NAN;
        t.transform.rotation.w = 1.0;
        assert!(e.to_string().contains("/tf_static transform camera -> velodyne"), "{e}");
        assert!(matches!(
            lookup_transform(&[t], "velodyne", "camera"),
            Err(CalibrationError::BadTransform { .. })
        ));
    }

    #[test]
    fn padded_image_rows_are_packed() {
        let img = Image {
            width: 2,
            height: 2,
            encoding: "mono8".into(),
            step: 4,
            data: vec![1, 2, 0, 0, 3, 4],
            ..Default::default()
        };
        assert_eq!(camera_image(&img).unwrap().pixels, vec![1, 2, 3, 4]);
        let huge = Image {
            width: u32::MAX,
            height: u32::MAX,
            step: u32::MAX,
            encoding: "rgb8".into(),
            ..img.clone()
        };
        assert!(matches!(camera_image(&huge), Err(Unusable::Layout(_))));
        let bad = Image { encoding: "yuv422".into(), ..img };
        assert_eq!(camera_image(&bad), Err(Unusable::Encoding("yuv422".into())));
    }
}
