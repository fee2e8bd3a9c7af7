"""Write a ROS 2 bag with Python `mcap-ros2-support` from the standard message definitions
(typed out here from the ROS 2 interfaces, independently of graft's Rust definitions), from
a KITTI-layout folder: bgr8 images (as OpenCV reads them), CameraInfo with P and R, a
PointCloud2 with extra fields around x/y/z (ring uint16 first, a float64 time last), the
LiDAR -> camera transform as a two-link /tf_static chain through base_link, and an
unrelated topic replay must ignore.

usage: write_ros2_bag.py KITTI_DIR OUT.mcap FRAMES
"""

import os
import sys

import cv2
import numpy as np
from mcap_ros2.writer import Writer

SEP = "=" * 80 + "\n"
TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
ROI = ("MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\nuint32 height\n"
       "uint32 width\nbool do_rectify\n")

IMAGE = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
         "uint8 is_bigendian\nuint32 step\nuint8[] data\n" + SEP + HEADER + SEP + TIME)
CAMERA_INFO = ("std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
               "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
               "uint32 binning_y\nRegionOfInterest roi\n" + SEP + HEADER + SEP + TIME + SEP + ROI)
POINT_CLOUD2 = ("std_msgs/Header header\nuint32 height\nuint32 width\nPointField[] fields\n"
                "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n"
                + SEP + HEADER + SEP + TIME + SEP +
                "MSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\n"
                "uint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\n"
                "uint32 offset\nuint8 datatype\nuint32 count\n")
TF_MESSAGE = ("geometry_msgs/TransformStamped[] transforms\n" + SEP +
              "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
              "Transform transform\n" + SEP + HEADER + SEP + TIME + SEP +
              "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n" + SEP +
              "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n" + SEP +
              "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n")
STRING = "string data\n"


def read_calib(path):
    values = {}
    for line in open(path):
        if ":" in line:
            key, rest = line.split(":", 1)
            values[key.strip()] = np.array([float(v) for v in rest.split()])
    return values


def quaternion(r):
    """Unit quaternion (x, y, z, w) of a rotation matrix (Shepperd's method)."""
    t = np.trace(r)
    if t > 0:
        s = np.sqrt(t + 1.0) * 2
        return ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s)
    i = int(np.argmax(np.diag(r)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = np.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k]) * 2
    q = [0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (r[j, i] + r[i, j]) / s
    q[k] = (r[k, i] + r[i, k]) / s
    return (q[0], q[1], q[2], (r[k, j] - r[j, k]) / s)


def header(ns, frame):
    return {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": frame}


def transform(parent, child, m, ns):
    u, _, vt = np.linalg.svd(m[:3, :3])
    x, y, z, w = quaternion(u @ vt)
    t = m[:3, 3]
    return {"header": header(ns, parent), "child_frame_id": child,
            "transform": {"translation": {"x": t[0], "y": t[1], "z": t[2]},
                          "rotation": {"x": x, "y": y, "z": z, "w": w}}}


def main():
    root, out, count = sys.argv[1], sys.argv[2], int(sys.argv[3])
    names = sorted(n[:-4] for n in os.listdir(os.path.join(root, "image_2")) if n.endswith(".png"))[:count]
    start = 1_700_000_000 * 1_000_000_000
    with open(out, "wb") as f:
        w = Writer(f)
        s_image = w.register_msgdef("sensor_msgs/msg/Image", IMAGE)
        s_info = w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO)
        s_cloud = w.register_msgdef("sensor_msgs/msg/PointCloud2", POINT_CLOUD2)
        s_tf = w.register_msgdef("tf2_msgs/msg/TFMessage", TF_MESSAGE)
        s_str = w.register_msgdef("std_msgs/msg/String", STRING)
        for i, name in enumerate(names):
            ns = start + i * 100_000_000
            calib = read_calib(os.path.join(root, "calib", name + ".txt"))
            p2, p3 = calib["P2"].reshape(3, 4), calib["P3"].reshape(3, 4)
            r0 = calib["R0_rect"].reshape(3, 3)
            tr = np.vstack([calib["Tr_velo_to_cam"].reshape(3, 4), [0, 0, 0, 1]])
            if i == 0:
                # camera_left <- base_link <- velodyne, so that velodyne -> camera_left is Tr.
                cam_base = np.eye(4)
                cam_base[:3, 3] = [0.1, -0.2, 0.3]
                base_velo = np.linalg.inv(cam_base) @ tr
                w.write_message("/tf_static", s_tf, {"transforms": [
                    transform("camera_left", "base_link", cam_base, ns),
                    transform("base_link", "velodyne", base_velo, ns)]}, log_time=ns, publish_time=ns)
            left = cv2.imread(os.path.join(root, "image_2", name + ".png"), cv2.IMREAD_COLOR)
            right = cv2.imread(os.path.join(root, "image_3", name + ".png"), cv2.IMREAD_COLOR)
            h, wd = left.shape[:2]
            for topic, p, frame in [("/camera/left/camera_info", p2, "camera_left"),
                                    ("/camera/right/camera_info", p3, "camera_right")]:
                w.write_message(topic, s_info, {
                    "header": header(ns, frame), "height": h, "width": wd, "distortion_model": "plumb_bob",
                    "d": [0.0] * 5, "k": list(p[:, :3].reshape(-1)), "r": list(r0.reshape(-1)),
                    "p": list(p.reshape(-1)), "binning_x": 0, "binning_y": 0,
                    "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}},
                    log_time=ns, publish_time=ns)
            for topic, img, frame in [("/camera/left/image_rect", left, "camera_left"),
                                      ("/camera/right/image_rect", right, "camera_right")]:
                w.write_message(topic, s_image, {
                    "header": header(ns, frame), "height": h, "width": wd, "encoding": "bgr8",
                    "is_bigendian": 0, "step": wd * 3, "data": img.tobytes()}, log_time=ns, publish_time=ns)
            scan = np.fromfile(os.path.join(root, "velodyne", name + ".bin"), dtype=np.float32).reshape(-1, 4)
            dtype = np.dtype([("ring", "<u2"), ("pad", "<u2"), ("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                              ("intensity", "<f4"), ("time", "<f8")])
            pts = np.zeros(len(scan), dtype=dtype)
            pts["ring"] = np.arange(len(scan)) % 64
            pts["x"], pts["y"], pts["z"], pts["intensity"] = scan[:, 0], scan[:, 1], scan[:, 2], scan[:, 3]
            pts["time"] = np.linspace(0.0, 0.1, len(scan))
            fields = [("ring", 0, 4), ("x", 4, 7), ("y", 8, 7), ("z", 12, 7), ("intensity", 16, 7), ("time", 20, 8)]
            w.write_message("/lidar/points", s_cloud, {
                "header": header(ns + 2_000_000, "velodyne"), "height": 1, "width": len(pts),
                "fields": [{"name": n, "offset": o, "datatype": d, "count": 1} for n, o, d in fields],
                "is_bigendian": False, "point_step": dtype.itemsize, "row_step": dtype.itemsize * len(pts),
                "data": pts.tobytes(), "is_dense": True}, log_time=ns + 2_000_000, publish_time=ns + 2_000_000)
            w.write_message("/diagnostics_text", s_str, {"data": f"frame {name}"}, log_time=ns, publish_time=ns)
        w.finish()


if __name__ == "__main__":
    main()
