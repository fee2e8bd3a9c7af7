//! Message definitions embedded in every file graft writes (`ros2msg` schema encoding): each
//! type's text followed by every type it depends on, in the concatenated form `ros2 bag`
//! writes, so Foxglove and the Python reader decode the file with no plugin and no ROS install.

/// A named ROS 2 message definition.
#[derive(Debug, Clone, Copy)]
pub struct MsgDef {
    /// `package/msg/Type`.
    pub name: &'static str,
    /// The type's own definition.
    pub text: &'static str,
    /// Types it uses (directly or not), as `package/Type`, each defined below.
    pub deps: &'static [&'static str],
}

const TIME: &str = "int32 sec\nuint32 nanosec\n";
const HEADER: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const IMAGE_TEXT: &str = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
uint8 is_bigendian\nuint32 step\nuint8[] data\n";
const ROI: &str = "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n";
const POINT_FIELD: &str = "uint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\n\
uint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n";
const VECTOR3: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
const TRANSFORM: &str = "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n";
const TRANSFORM_STAMPED: &str =
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n";

/// The text of a dependency, by `package/Type`.
fn dep_text(name: &str) -> &'static str {
    match name {
        "builtin_interfaces/Time" => TIME,
        "std_msgs/Header" => HEADER,
        "sensor_msgs/Image" => IMAGE_TEXT,
        "sensor_msgs/RegionOfInterest" => ROI,
        "sensor_msgs/PointField" => POINT_FIELD,
        "geometry_msgs/Vector3" => VECTOR3,
        "geometry_msgs/Quaternion" => QUATERNION,
        "geometry_msgs/Transform" => TRANSFORM,
        "geometry_msgs/TransformStamped" => TRANSFORM_STAMPED,
        other => unreachable!("no definition for {other}"),
    }
}

/// `sensor_msgs/msg/Image`: the input images, and the disparity inside `DisparityImage`.
pub const IMAGE: MsgDef = MsgDef {
    name: "sensor_msgs/msg/Image",
    text: IMAGE_TEXT,
    deps: &["std_msgs/Header", "builtin_interfaces/Time"],
};

/// `sensor_msgs/msg/CompressedImage`: image_transport's `compressed` images.
pub const COMPRESSED_IMAGE: MsgDef = MsgDef {
    name: "sensor_msgs/msg/CompressedImage",
    text: "std_msgs/Header header\nstring format\nuint8[] data\n",
    deps: &["std_msgs/Header", "builtin_interfaces/Time"],
};

/// `sensor_msgs/msg/CameraInfo`: each camera's intrinsics, distortion and rectification.
pub const CAMERA_INFO: MsgDef = MsgDef {
    name: "sensor_msgs/msg/CameraInfo",
    text: "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\nfloat64[] d\n\
float64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\nuint32 binning_y\n\
sensor_msgs/RegionOfInterest roi\n",
    deps: &["std_msgs/Header", "builtin_interfaces/Time", "sensor_msgs/RegionOfInterest"],
};

/// `sensor_msgs/msg/PointCloud2`: the LiDAR scans and the back-projected result cloud.
pub const POINT_CLOUD2: MsgDef = MsgDef {
    name: "sensor_msgs/msg/PointCloud2",
    text: "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n\
bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
    deps: &["std_msgs/Header", "builtin_interfaces/Time", "sensor_msgs/PointField"],
};

/// `tf2_msgs/msg/TFMessage`: `/tf_static`, the LiDAR-to-camera transform among others.
pub const TF_MESSAGE: MsgDef = MsgDef {
    name: "tf2_msgs/msg/TFMessage",
    text: "geometry_msgs/TransformStamped[] transforms\n",
    deps: &[
        "geometry_msgs/TransformStamped",
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "geometry_msgs/Transform",
        "geometry_msgs/Vector3",
        "geometry_msgs/Quaternion",
    ],
};

/// `stereo_msgs/msg/DisparityImage`: graftd's results on `/graft/disparity`.
pub const DISPARITY_IMAGE: MsgDef = MsgDef {
    name: "stereo_msgs/msg/DisparityImage",
    text: "std_msgs/Header header\nsensor_msgs/Image image\nfloat32 f\nfloat32 t\n\
sensor_msgs/RegionOfInterest valid_window\nfloat32 min_disparity\nfloat32 max_disparity\nfloat32 delta_d\n",
    deps: &[
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "sensor_msgs/Image",
        "sensor_msgs/RegionOfInterest",
    ],
};

/// `graft_msgs/msg/Status`: one per result, beside `/graft/disparity` with the same header.
pub const GRAFT_STATUS: &str = "\
# graft's status of one disparity result (graftd's DisparityHeader, schema graft.DisparityHeader.v3).
# header: the left image's stamp and frame_id, as on /graft/disparity.
std_msgs/Header header
# Bits of status_bits (graft_schemas::ResultStatus).
uint32 DEADLINE_REACHED=1
uint32 CONVERGED_EARLY=2
uint32 PREFILL_ONLY=4
uint32 MISSING_LIDAR=8
uint32 DEGRADED_INPUT=16
uint32 DEADLINE_MISSED=32
uint32 MAX_ITERATIONS=64
uint32 MISSING_CALIBRATION=128
uint32 NON_FINITE_OUTPUT=256
uint32 LIDAR_MISREGISTERED=512
# graft's frame id (the sequence number the producer gave the frame).
uint64 frame_id
# Refinement iterations the anytime loop ran.
uint32 iterations
uint32 status_bits
# The names of the set bits, lower case (e.g. \"deadline_reached\").
string[] status_flags
# True when the result was published before its deadline.
bool deadline_held
# LiDAR guidance used: none, naive, ipbasic or neural.
string guidance
uint32 lidar_points_used
# Per-stage wall times in microseconds, as graftd measured them.
uint32 preprocess_us
uint32 projection_us
uint32 prefill_us
uint32 encoder_us
uint32 iterations_us
uint32 upsample_us
uint32 publish_us
uint32 total_us
# From the frame's publication by graft-bag to the result's arrival (0 when recorded live).
uint32 latency_us
# graftd's LiDAR-camera registration check: unchecked, agrees, inconclusive, poor,
# rectified_frame_better (try --camera-frame rectified) or shift_better (the extrinsic looks
# off by registration_shift_x_px, registration_shift_y_px).
string registration
# Share of textured LiDAR points whose best stereo match is within 1 px of their LiDAR
# disparity, for the calibration as given (about 0.23 by chance) and for the best alternative.
float32 registration_score
float32 registration_alternative_score
float32 registration_shift_x_px
float32 registration_shift_y_px
";

/// `graft_msgs/msg/Status`, named, with [`GRAFT_STATUS`] as its text.
pub const STATUS: MsgDef = MsgDef {
    name: "graft_msgs/msg/Status",
    text: GRAFT_STATUS,
    deps: &["std_msgs/Header", "builtin_interfaces/Time"],
};

/// `graft_msgs/msg/Calibration`: the rig calibration exactly as graftd receives it.
pub const CALIBRATION: MsgDef = MsgDef {
    name: "graft_msgs/msg/Calibration",
    text: "\
# graft's stereo rig calibration in KITTI's conventions, row-major: a LiDAR point X projects
# to the left image as p_left * r0_rect * velo_to_cam * [X; 1]. Written beside the standard
# CameraInfo and /tf_static so that graft-bag replays it bit for bit.
std_msgs/Header header
float64[12] p_left
float64[12] p_right
float64[9] r0_rect
float64[12] velo_to_cam
",
    deps: &["std_msgs/Header", "builtin_interfaces/Time"],
};

impl MsgDef {
    /// The full `ros2msg` schema: the type's text, then `MSG:` sections for its dependencies.
    pub fn schema_text(&self) -> String {
        let mut out = self.text.to_string();
        for dep in self.deps {
            out.push_str(&"=".repeat(80));
            out.push_str("\nMSG: ");
            out.push_str(dep);
            out.push('\n');
            out.push_str(dep_text(dep));
        }
        out
    }
}
