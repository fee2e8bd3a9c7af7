"""Write a rosbag2 folder with Python `rosbags` (its own CDR serializer and ROS 2 Humble's
message definitions, independent of graft's code and of the mcap writer) from a KITTI-layout
folder: CameraInfo, the LiDAR -> camera transform on /tf_static, PointCloud2, and the images
as sensor_msgs/Image (bgr8) or sensor_msgs/CompressedImage (png or jpeg, encoded by OpenCV,
with image_transport's `format` string).

usage: write_rosbag2.py KITTI_DIR OUT_DIR FRAMES sqlite3|mcap raw|png|jpeg [split] [tf=rectified]

`split`: the second half of the frames goes into a second storage file, listed after the
first in metadata.yaml (as `ros2 bag record --max-bag-size` splits). `tf=rectified`: the
/tf_static transform reaches the left camera's rectified frame (R0_rect and the offset of
KITTI's reference camera folded in), as some KITTI converters write it, while CameraInfo keeps
R = R0_rect and the left P's Tx.
"""

import os
import shutil
import sys

import cv2
import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore


def read_calib(path):
    values = {}
    for line in open(path):
        if ":" in line:
            key, rest = line.split(":", 1)
            values[key.strip()] = np.array([float(v) for v in rest.split()])
    return values


def main():
    root, out, count, storage, images = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4], sys.argv[5]
    split, rectified_tf = "split" in sys.argv[6:], "tf=rectified" in sys.argv[6:]
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def header(ns, frame):
        return Header(stamp=Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame)

    names = sorted(n[:-4] for n in os.listdir(os.path.join(root, "image_2")) if n.endswith(".png"))[:count]
    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}[storage]
    start = 1_700_000_000 * 1_000_000_000
    parts = [(out, names[: (len(names) + 1) // 2], 0), (out + ".part2", names[(len(names) + 1) // 2:], (len(names) + 1) // 2)] \
        if split else [(out, names, 0)]
    for folder, part, first in parts:
        write_part(folder, part, first, root, ts, plugin, images, rectified_tf, start, T, header)
    if split:
        merge(out, out + ".part2")


def merge(out, second):
    """Moves the second folder's storage file into `out` and lists it in out's metadata.yaml."""
    from ruamel.yaml import YAML

    yaml = YAML()
    meta_path = os.path.join(out, "metadata.yaml")
    meta = yaml.load(open(meta_path))
    other = yaml.load(open(os.path.join(second, "metadata.yaml")))
    info, extra = meta["rosbag2_bagfile_information"], other["rosbag2_bagfile_information"]
    name = os.path.basename(out)
    moved = []
    for rel in extra["relative_file_paths"]:
        ext = rel.rsplit(".", 1)[1]
        target = f"{name}_1.{ext}"
        shutil.move(os.path.join(second, rel), os.path.join(out, target))
        moved.append((rel, target))
    info["relative_file_paths"] = list(info["relative_file_paths"]) + [t for _, t in moved]
    for f in extra.get("files", []):
        f["path"] = dict(moved)[f["path"]]
        info["files"].append(f)
    info["message_count"] = info["message_count"] + extra["message_count"]
    counts = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    for t in extra["topics_with_message_count"]:
        name_ = t["topic_metadata"]["name"]
        if name_ in counts:
            counts[name_]["message_count"] += t["message_count"]
        else:
            info["topics_with_message_count"].append(t)
    end = extra["starting_time"]["nanoseconds_since_epoch"] + extra["duration"]["nanoseconds"]
    info["duration"]["nanoseconds"] = end - info["starting_time"]["nanoseconds_since_epoch"]
    yaml.dump(meta, open(meta_path, "w"))
    shutil.rmtree(second)


def write_part(out, names, first, root, ts, plugin, images, rectified_tf, start, T, header):
    Image, Compressed = T["sensor_msgs/msg/Image"], T["sensor_msgs/msg/CompressedImage"]
    Info, Roi = T["sensor_msgs/msg/CameraInfo"], T["sensor_msgs/msg/RegionOfInterest"]
    Cloud, Field = T["sensor_msgs/msg/PointCloud2"], T["sensor_msgs/msg/PointField"]
    Tf, Stamped = T["tf2_msgs/msg/TFMessage"], T["geometry_msgs/msg/TransformStamped"]
    Transform, Vec3, Quat = T["geometry_msgs/msg/Transform"], T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    with Writer(out, version=8, storage_plugin=plugin) as w:
        image_type = Image if images == "raw" else Compressed
        conn = {}
        for topic, msgtype in [("/tf_static", Tf), ("/camera/left/camera_info", Info), ("/camera/right/camera_info", Info),
                               ("/camera/left/image_rect", image_type), ("/camera/right/image_rect", image_type),
                               ("/lidar/points", Cloud)]:
            conn[topic] = w.add_connection(topic, msgtype.__msgtype__, typestore=ts)

        def write(topic, msg, ns):
            w.write(conn[topic], ns, ts.serialize_cdr(msg, msg.__msgtype__))

        for i, name in enumerate(names, start=first):
            ns = start + i * 100_000_000
            calib = read_calib(os.path.join(root, "calib", name + ".txt"))
            p2, p3 = calib["P2"].reshape(3, 4), calib["P3"].reshape(3, 4)
            r0 = calib["R0_rect"].reshape(3, 3)
            tr = calib["Tr_velo_to_cam"].reshape(3, 4)
            if rectified_tf:
                offset = np.linalg.solve(p2[:, :3], p2[:, 3])
                tr = np.hstack([r0 @ tr[:, :3], (r0 @ tr[:, 3] + offset)[:, None]])
            if i == 0:
                q = _quaternion(tr[:, :3])
                write("/tf_static", Tf(transforms=[Stamped(
                    header=header(ns, "camera_left"), child_frame_id="velodyne",
                    transform=Transform(translation=Vec3(x=tr[0, 3], y=tr[1, 3], z=tr[2, 3]),
                                        rotation=Quat(x=q[0], y=q[1], z=q[2], w=q[3])))]), ns)
            left = cv2.imread(os.path.join(root, "image_2", name + ".png"), cv2.IMREAD_COLOR)
            right = cv2.imread(os.path.join(root, "image_3", name + ".png"), cv2.IMREAD_COLOR)
            h, wd = left.shape[:2]
            for topic, p, frame in [("/camera/left/camera_info", p2, "camera_left"),
                                    ("/camera/right/camera_info", p3, "camera_right")]:
                write(topic, Info(header=header(ns, frame), height=h, width=wd, distortion_model="plumb_bob",
                                  d=np.zeros(5), k=p[:, :3].reshape(-1).copy(), r=r0.reshape(-1).copy(),
                                  p=p.reshape(-1).copy(), binning_x=0, binning_y=0,
                                  roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)), ns)
            for topic, img, frame in [("/camera/left/image_rect", left, "camera_left"),
                                      ("/camera/right/image_rect", right, "camera_right")]:
                if images == "raw":
                    msg = Image(header=header(ns, frame), height=h, width=wd, encoding="bgr8", is_bigendian=0,
                                step=wd * 3, data=np.frombuffer(img.tobytes(), dtype=np.uint8))
                else:
                    ok, data = cv2.imencode("." + images, img)
                    assert ok
                    msg = Compressed(header=header(ns, frame), format=f"bgr8; {images} compressed bgr8",
                                     data=data.reshape(-1))
                write(topic, msg, ns)
            scan = np.fromfile(os.path.join(root, "velodyne", name + ".bin"), dtype=np.float32).reshape(-1, 4)
            fields = [Field(name=n, offset=4 * k, datatype=7, count=1) for k, n in enumerate("x y z intensity".split())]
            write("/lidar/points", Cloud(header=header(ns, "velodyne"), height=1, width=len(scan), fields=fields,
                                         is_bigendian=False, point_step=16, row_step=16 * len(scan),
                                         data=np.frombuffer(scan.tobytes(), dtype=np.uint8), is_dense=True), ns)


def _quaternion(r):
    """Unit quaternion (x, y, z, w) of the rotation nearest `r` (Shepperd's method)."""
    u, _, vt = np.linalg.svd(r)
    r = u @ vt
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


if __name__ == "__main__":
    main()
