"""An independent ROS 2 peer for graft-ros2's tests: Python Cyclone DDS (the DDS ROS 2's
rmw_cyclonedds uses) with the IDL types named as ROS 2 generates them.

Run inside a private network namespace (the Rust test makes it). Starts graft-ros2 (which
starts graftd), publishes a KITTI-layout folder's frames as a stereo driver and a LiDAR driver
would (camera_info with every image, /tf_static latched, images and clouds sharing a stamp),
one frame at a time once the previous result came back, and decodes everything graft-ros2
publishes. Prints a JSON summary; each disparity and depth image is written raw
(little-endian float32) into OUT_DIR for the Rust test to compare, and so is the calibration
the messages describe (calib_published.txt, KITTI layout).

usage: ros2_peer.py KITTI_DIR OUT_DIR FRAMES -- GRAFT_ROS2 [ARGS...]
"""

import gc
import json
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.annotations import final
import cyclonedds.idl.types as t
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic


# ROS 2's IDL names: package::msg::dds_::Type_.
@final
@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: t.int32
    nanosec: t.uint32


@final
@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@final
@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: t.uint32
    width: t.uint32
    encoding: str
    is_bigendian: t.uint8
    step: t.uint32
    data: t.sequence[t.uint8]


@final
@dataclass
class RegionOfInterest(IdlStruct, typename="sensor_msgs::msg::dds_::RegionOfInterest_"):
    x_offset: t.uint32
    y_offset: t.uint32
    height: t.uint32
    width: t.uint32
    do_rectify: bool


@final
@dataclass
class CameraInfo(IdlStruct, typename="sensor_msgs::msg::dds_::CameraInfo_"):
    header: Header
    height: t.uint32
    width: t.uint32
    distortion_model: str
    d: t.sequence[t.float64]
    k: t.array[t.float64, 9]
    r: t.array[t.float64, 9]
    p: t.array[t.float64, 12]
    binning_x: t.uint32
    binning_y: t.uint32
    roi: RegionOfInterest


@final
@dataclass
class PointField(IdlStruct, typename="sensor_msgs::msg::dds_::PointField_"):
    name: str
    offset: t.uint32
    datatype: t.uint8
    count: t.uint32


@final
@dataclass
class PointCloud2(IdlStruct, typename="sensor_msgs::msg::dds_::PointCloud2_"):
    header: Header
    height: t.uint32
    width: t.uint32
    fields: t.sequence[PointField]
    is_bigendian: bool
    point_step: t.uint32
    row_step: t.uint32
    data: t.sequence[t.uint8]
    is_dense: bool


@final
@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: t.float64
    y: t.float64
    z: t.float64


@final
@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: t.float64
    y: t.float64
    z: t.float64
    w: t.float64


@final
@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3
    rotation: Quaternion


@final
@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header
    child_frame_id: str
    transform: Transform


@final
@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: t.sequence[TransformStamped]


@final
@dataclass
class DisparityImage(IdlStruct, typename="stereo_msgs::msg::dds_::DisparityImage_"):
    header: Header
    image: Image
    f: t.float32
    t: t.float32
    valid_window: RegionOfInterest
    min_disparity: t.float32
    max_disparity: t.float32
    delta_d: t.float32


@final
@dataclass
class Status(IdlStruct, typename="graft_msgs::msg::dds_::Status_"):
    header: Header
    frame_id: t.uint64
    iterations: t.uint32
    status_bits: t.uint32
    status_flags: t.sequence[str]
    deadline_held: bool
    guidance: str
    lidar_points_used: t.uint32
    preprocess_us: t.uint32
    projection_us: t.uint32
    prefill_us: t.uint32
    encoder_us: t.uint32
    iterations_us: t.uint32
    upsample_us: t.uint32
    publish_us: t.uint32
    total_us: t.uint32
    latency_us: t.uint32
    registration: str
    registration_score: t.float32
    registration_alternative_score: t.float32
    registration_shift_x_px: t.float32
    registration_shift_y_px: t.float32


@final
@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str
    value: str


@final
@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: t.uint8
    name: str
    message: str
    hardware_id: str
    values: t.sequence[KeyValue]


@final
@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header
    status: t.sequence[DiagnosticStatus]


def kitti_calib(path):
    rows = {}
    for line in open(path):
        if ":" in line:
            key, values = line.split(":", 1)
            rows[key.strip()] = np.array([float(v) for v in values.split()])
    velo = rows["Tr_velo_to_cam"].reshape(3, 4)
    return rows["P2"].reshape(3, 4), rows["P3"].reshape(3, 4), rows["R0_rect"].reshape(3, 3), velo


def quaternion(m):
    """A rotation matrix's unit quaternion (x, y, z, w), Shepperd's method."""
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        return ((m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s)
    i = int(np.argmax([m[0, 0], m[1, 1], m[2, 2]]))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
    q = [0.0, 0.0, 0.0, 0.0]
    q[i] = 0.25 * s
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
    q[3] = (m[k, j] - m[j, k]) / s
    return tuple(q)


def header(stamp_ns, frame):
    return Header(Time(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000), frame)


def stamp(h):
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def cpu_seconds(pid):
    """User + system CPU time of a process so far (its /proc stat)."""
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench(kitti, names, frames, hz, node, log, writers, readers, calib):
    """The node's own latency and CPU: one KITTI frame (`names[0]`, the folder's last) published
    `frames` times at `hz` with fresh stamps; each disparity's arrival timed on a thread of its
    own. Returns per frame the ROS-in to ROS-out time, graftd's own total and the node's
    iceoryx2 round trip (Status), and the node's CPU."""
    left, right, left_info, right_info, points = writers
    p2, p3, r0 = calib
    name = names[0]
    rgb = [cv2.cvtColor(cv2.imread(os.path.join(kitti, d, f"{name}.png")), cv2.COLOR_BGR2RGB)
           for d in ("image_2", "image_3")]
    h, w = rgb[0].shape[:2]
    pixels = [img.tobytes() for img in rgb]
    scan = np.fromfile(os.path.join(kitti, "velodyne", f"{name}.bin"), dtype=np.float32).reshape(-1, 4)
    fields = [PointField(n, 4 * k, 7, 1) for k, n in enumerate(("x", "y", "z", "intensity"))]
    received, status = {}, {}
    stop = threading.Event()

    def receive():
        while not stop.is_set():
            busy = False
            for msg in readers["disparity"].take(N=4):
                if hasattr(msg, "header"):
                    received[stamp(msg.header)] = time.monotonic_ns()
                    busy = True
            for msg in readers["status"].take(N=4):
                if hasattr(msg, "header"):
                    status[stamp(msg.header)] = (msg.total_us, msg.latency_us, msg.iterations)
            for kind in ("depth", "confidence", "points2", "diagnostics"):
                readers[kind].take(N=8)
            if not busy:
                time.sleep(0.0005)
    thread = threading.Thread(target=receive, daemon=True)
    thread.start()
    sent = {}
    cpu0, t0 = cpu_seconds(node.pid), time.monotonic()
    for i in range(frames):
        due = t0 + i / hz
        time.sleep(max(0.0, due - time.monotonic()))
        stamp_ns = 1_700_000_000_000_000_000 + i * 100_000_000
        for info_writer, p, frame in ((left_info, p2, "camera_left"), (right_info, p3, "camera_right")):
            info_writer.write(CameraInfo(header(stamp_ns, frame), h, w, "plumb_bob", [0.0] * 5,
                                         list(p[:, :3].ravel()), list(r0.ravel()), list(p.ravel()), 0, 0,
                                         RegionOfInterest(0, 0, 0, 0, False)))
        points.write(PointCloud2(header(stamp_ns, "lidar"), 1, len(scan), fields, False, 16, 16 * len(scan),
                                 scan.tobytes(), True))
        left.write(Image(header(stamp_ns, "camera_left"), h, w, "rgb8", 0, 3 * w, pixels[0]))
        right.write(Image(header(stamp_ns, "camera_right"), h, w, "rgb8", 0, 3 * w, pixels[1]))
        sent[stamp_ns] = time.monotonic_ns()
    time.sleep(3.0)
    stop.set()
    thread.join()
    cpu = cpu_seconds(node.pid) - cpu0
    node.send_signal(signal.SIGINT)
    try:
        node.wait(30)
    except subprocess.TimeoutExpired:
        node.kill()
    rows = [((received[s] - sent[s]) / 1e6, status[s][0] / 1e3, status[s][1] / 1e3, status[s][2])
            for s in sent if s in received and s in status]
    return {"frame": name, "width": w, "height": h, "points": len(scan), "hz": hz, "frames": frames,
            "results": len(rows), "ros_in_to_out_ms": [r[0] for r in rows], "graftd_total_ms": [r[1] for r in rows],
            "node_round_trip_ms": [r[2] for r in rows], "iterations": [r[3] for r in rows],
            "node_cpu_s": cpu, "seconds": frames / hz, "log": "".join(log)[-4000:], "exit": node.returncode}


def publish_cameras(writers, kitti, name, stamp_ns, p2, p3, rect):
    """One frame of a stereo driver: both camera_infos, then both images (rgb8)."""
    left, right, left_info, right_info = writers
    rgb = [cv2.cvtColor(cv2.imread(os.path.join(kitti, d, f"{name}.png")), cv2.COLOR_BGR2RGB)
           for d in ("image_2", "image_3")]
    h, w = rgb[0].shape[:2]
    for info_writer, p, frame in ((left_info, p2, "camera_left"), (right_info, p3, "camera_right")):
        info_writer.write(CameraInfo(header(stamp_ns, frame), h, w, "plumb_bob", [0.0] * 5,
                                     list(p[:, :3].ravel()), list(rect.ravel()), list(p.ravel()), 0, 0,
                                     RegionOfInterest(0, 0, 0, 0, False)))
    return rgb


def driver(kitti):
    """A stereo driver as a process of its own (`--driver KITTI`): prints `ready` once graft-ros2
    matched its writers, then per stdin line `NAME STAMP_NS` publishes that frame's camera_infos
    and images and prints `sent`. The peer SIGKILLs it to test a driver that dies."""
    cam = DomainParticipant(0)
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=1_000_000_000), Policy.History.KeepLast(5))
    w = lambda name, kind: DataWriter(cam, Topic(cam, f"rt/{name}", kind), qos=reliable)
    writers = (w("left/image_rect", Image), w("right/image_rect", Image),
               w("left/camera_info", CameraInfo), w("right/camera_info", CameraInfo))
    deadline = time.time() + 30
    while time.time() < deadline and not all(x.get_matched_subscriptions() for x in writers):
        time.sleep(0.05)
    print("ready", flush=True)
    first = True
    for line in sys.stdin:
        name, stamp_ns = line.split()
        stamp_ns = int(stamp_ns)
        p2, p3, r0, _ = kitti_calib(os.path.join(kitti, "calib", f"{name}.txt"))
        rgb = publish_cameras(writers, kitti, name, stamp_ns, p2, p3, r0)
        if first:
            # DDS keeps no order across topics: on a slow machine graft-ros2 took this
            # driver's first image pair before its camera_infos and dropped it, as it should
            # ("before both camera_infos"). This test is about the driver dying, not that.
            time.sleep(0.5)
            first = False
        h, width = rgb[0].shape[:2]
        for writer_, img, frame in ((writers[0], rgb[0], "camera_left"), (writers[1], rgb[1], "camera_right")):
            writer_.write(Image(header(stamp_ns, frame), h, width, "rgb8", 0, 3 * width, img.tobytes()))
        print("sent", flush=True)


def main():
    if sys.argv[1] == "--driver":
        return driver(sys.argv[2])
    sep = sys.argv.index("--")
    kitti, out_dir, frames = sys.argv[1], sys.argv[2], int(sys.argv[3])
    node_cmd = sys.argv[sep + 1:]
    os.makedirs(out_dir, exist_ok=True)
    bench_hz = float(os.environ.get("GRAFT_PEER_BENCH_HZ", "0"))
    names = sorted(f[:-4] for f in os.listdir(os.path.join(kitti, "image_2")))
    # The frames sent (a bench sends its one frame FRAMES times).
    names = names[-1:] if bench_hz else names[:frames]

    dp = DomainParticipant(0)
    sensor = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=1_000_000_000), Policy.History.KeepLast(5))
    latched = Qos(Policy.Reliability.Reliable(max_blocking_time=1_000_000_000),
                  Policy.Durability.TransientLocal, Policy.History.KeepLast(1))
    writer = lambda name, kind, qos: DataWriter(dp, Topic(dp, f"rt/{name}", kind), qos=qos)
    reader = lambda name, kind: DataReader(dp, Topic(dp, f"rt/{name}", kind), qos=reliable)
    # Raw images (GRAFT_PEER_RAW): on image_raw, with camera_infos whose rectification is the
    # identity (D = 0, R = I, K = P's left 3x3).
    raw = os.environ.get("GRAFT_PEER_RAW") == "1"
    image_topic = "image_raw" if raw else "image_rect"

    def stereo_driver():
        """The stereo camera driver: its own participant, as a driver process has."""
        cam = DomainParticipant(0)
        w = lambda name, kind: DataWriter(cam, Topic(cam, f"rt/{name}", kind), qos=reliable)
        return (cam, w(f"left/{image_topic}", Image), w(f"right/{image_topic}", Image),
                w("left/camera_info", CameraInfo), w("right/camera_info", CameraInfo))
    cam, left, right, left_info, right_info = stereo_driver()
    points = writer("points", PointCloud2, reliable)
    # GRAFT_PEER_TF_DYNAMIC: the LiDAR transform on /tf (a LiDAR that may move) instead.
    tf_dynamic = os.environ.get("GRAFT_PEER_TF_DYNAMIC") == "1"
    tf_static = writer("tf", TFMessage, reliable) if tf_dynamic else writer("tf_static", TFMessage, latched)
    readers = {"disparity": reader("disparity", DisparityImage), "depth": reader("depth", Image),
               "confidence": reader("confidence", Image), "points2": reader("points2", PointCloud2),
               "status": reader("status", Status), "diagnostics": reader("diagnostics", DiagnosticArray)}

    # A fault: graftd run by the peer itself (the node attaches to it), killed before frame
    # GRAFT_PEER_KILL_GRAFTD_AT and started again after that frame was sent.
    graftd_cmd = os.environ.get("GRAFT_PEER_GRAFTD", "").split()
    kill_at = int(os.environ.get("GRAFT_PEER_KILL_GRAFTD_AT", "-1"))

    def start_graftd():
        p = subprocess.Popen(graftd_cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        for line in p.stdout:
            if "graftd ready" in line:
                break
        threading.Thread(target=lambda: [None for _ in p.stdout], daemon=True).start()
        return p
    graftd = start_graftd() if graftd_cmd else None

    node = subprocess.Popen(node_cmd, stderr=subprocess.PIPE, text=True)
    log = []
    ready = threading.Event()

    def drain():
        for line in node.stderr:
            log.append(line)
            if "graft-ros2 ready" in line:
                ready.set()
    threading.Thread(target=drain, daemon=True).start()
    if not ready.wait(180):
        node.kill()
        sys.exit("graft-ros2 did not get ready:\n" + "".join(log))
    # Discovery: every writer matched by graft-ros2's readers, every reader by its writers.
    deadline = time.time() + 60
    endpoints = [left, right, left_info, right_info, points, tf_static]
    while time.time() < deadline and not (all(w.get_matched_subscriptions() for w in endpoints)
                                          and all(r.get_matched_publications() for r in readers.values())):
        time.sleep(0.1)
    if time.time() >= deadline:
        node.kill()
        sys.exit("no DDS match with graft-ros2:\n" + "".join(log))
    del endpoints  # the stereo driver's writers must go with it when it restarts

    p2, p3, r0, velo = kitti_calib(os.path.join(kitti, "calib", f"{names[0]}.txt"))
    q = np.array(quaternion(velo[:, :3]))
    qx, qy, qz, qw = q / np.linalg.norm(q)  # KITTI's matrix is orthonormal only to ~1e-7
    tf = TransformStamped(header(0, "camera_left"), "lidar",
                          Transform(Vector3(*velo[:, 3]), Quaternion(qx, qy, qz, qw)))
    tf_static.write(TFMessage([tf]))
    # The calibration these messages describe, for `graftd infer` to compare with: the KITTI
    # file with Tr_velo_to_cam as the quaternion gives it back (a rigid motion; KITTI's own
    # matrix is orthonormal only to ~1e-7).
    with open(os.path.join(kitti, "calib", f"{names[0]}.txt")) as f:
        lines = [l for l in f.read().splitlines() if l and not l.startswith("Tr_velo_to_cam")]
    rotation = np.array([
        [1 - 2 * (qy * qy + qz * qz), 2 * (qx * qy - qz * qw), 2 * (qx * qz + qy * qw)],
        [2 * (qx * qy + qz * qw), 1 - 2 * (qx * qx + qz * qz), 2 * (qy * qz - qx * qw)],
        [2 * (qx * qz - qy * qw), 2 * (qy * qz + qx * qw), 1 - 2 * (qx * qx + qy * qy)]])
    published = np.hstack([rotation, velo[:, 3:]])
    lines.append("Tr_velo_to_cam: " + " ".join(repr(float(v)) for v in published.ravel()))
    with open(os.path.join(out_dir, "calib_published.txt"), "w") as f:
        f.write("\n".join(lines) + "\n")

    if bench_hz:
        json.dump(bench(kitti, names, frames, bench_hz, node, log,
                        (left, right, left_info, right_info, points), readers, (p2, p3, r0)), sys.stdout)
        return

    got = {k: [] for k in readers}
    summary = {"sent": [], "disparity": [], "depth": [], "confidence": [], "points2": [], "status": [],
               "diagnostics": []}
    # Faults: from this frame on, the right camera_info says a baseline 10 % longer; the LiDAR
    # stops; the stereo driver goes away (its participant deleted) and a new one starts.
    change_at = int(os.environ.get("GRAFT_PEER_CHANGE_BASELINE_AT", "-1"))
    lidar_stops_at = int(os.environ.get("GRAFT_PEER_LIDAR_STOPS_AT", "-1"))
    cameras_restart_at = int(os.environ.get("GRAFT_PEER_CAMERAS_RESTART_AT", "-1"))

    # A fault: the stereo driver is a process of its own, SIGKILLed before this frame and
    # started again.
    driver_killed_at = int(os.environ.get("GRAFT_PEER_DRIVER_KILLED_AT", "-1"))

    def start_driver():
        d = subprocess.Popen([sys.executable, __file__, "--driver", kitti], stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
        assert d.stdout.readline().strip() == "ready"
        return d
    driver_proc = start_driver() if driver_killed_at >= 0 else None

    def collect():
        for kind, r in readers.items():
            for msg in r.take(N=16):
                if not hasattr(msg, "header"):
                    continue  # an InvalidSample (no fields)
                got[kind].append(msg)

    for i, name in enumerate(names):
        stamp_ns = 1_700_000_000_000_000_000 + i * 100_000_000
        if graftd is not None and i == kill_at:
            graftd.kill()
            graftd.wait()
            end = time.time() + 2.5  # the node's /diagnostics sees it gone
            while time.time() < end:
                collect()
                time.sleep(0.05)
        if i == cameras_restart_at:
            del cam, left, right, left_info, right_info
            gc.collect()  # the participant is deleted: its writers leave the graph
            time.sleep(1.0)
            cam, left, right, left_info, right_info = stereo_driver()
            deadline = time.time() + 30
            while time.time() < deadline and not all(
                    x.get_matched_subscriptions() for x in (left, right, left_info, right_info)):
                time.sleep(0.05)
        if driver_proc is not None and i == driver_killed_at:
            driver_proc.kill()  # SIGKILL: no goodbye on the graph, its lease runs out
            driver_proc.wait()
            time.sleep(1.0)
            driver_proc = start_driver()
        p3_now = p3.copy()
        if 0 <= change_at <= i:
            p3_now[0, 3] = p2[0, 3] + (p3[0, 3] - p2[0, 3]) * 1.1
        rect = np.eye(3) if raw else r0
        if driver_proc is None:
            rgb = publish_cameras((left, right, left_info, right_info), kitti, name, stamp_ns, p2, p3_now, rect)
            h, w = rgb[0].shape[:2]
        scan = np.fromfile(os.path.join(kitti, "velodyne", f"{name}.bin"), dtype=np.float32).reshape(-1, 4)
        fields = [PointField(n, 4 * k, 7, 1) for k, n in enumerate(("x", "y", "z", "intensity"))]
        if tf_dynamic:  # /tf is volatile: broadcast with every frame, as tf2 does
            tf.header = header(stamp_ns, "camera_left")
            tf_static.write(TFMessage([tf]))
        if not 0 <= lidar_stops_at <= i:
            points.write(PointCloud2(header(stamp_ns, "lidar"), 1, len(scan), fields, False, 16, 16 * len(scan),
                                     scan.tobytes(), True))
        time.sleep(0.05)  # the scan is in before the images that close the frame
        if driver_proc is None:
            for writer_, img, frame in ((left, rgb[0], "camera_left"), (right, rgb[1], "camera_right")):
                writer_.write(Image(header(stamp_ns, frame), h, w, "rgb8", 0, 3 * w, img.tobytes()))
        else:
            driver_proc.stdin.write(f"{name} {stamp_ns}\n")
            driver_proc.stdin.flush()
            assert driver_proc.stdout.readline().strip() == "sent"
        summary["sent"].append({"name": name, "stamp_ns": stamp_ns})
        until = time.time() + (1.5 if i == kill_at else 60)
        while time.time() < until and not any(stamp(m.header) == stamp_ns for m in got["status"]):
            collect()
            time.sleep(0.02)
        if graftd is not None and i == kill_at:
            graftd = start_graftd()
            time.sleep(1.5)  # the node offers the calibration again within a second
    end = time.time() + 2.5  # at least two /diagnostics periods after the last frame
    while time.time() < end:
        collect()
        time.sleep(0.05)

    node.send_signal(signal.SIGINT)
    try:
        node.wait(30)
    except subprocess.TimeoutExpired:
        node.kill()
    if driver_proc is not None:
        driver_proc.stdin.close()
        driver_proc.wait(10)
    if graftd is not None:
        graftd.send_signal(signal.SIGINT)
        try:
            graftd.wait(30)
        except subprocess.TimeoutExpired:
            graftd.kill()

    for kind in ("disparity", "depth", "confidence"):
        for k, msg in enumerate(got[kind]):
            image = msg.image if kind == "disparity" else msg
            path = f"{kind}_{k:04d}.f32"
            with open(os.path.join(out_dir, path), "wb") as raw:
                raw.write(bytes(image.data))
            entry = {"file": path, "stamp_ns": stamp(msg.header), "frame_id": msg.header.frame_id,
                     "width": image.width, "height": image.height, "encoding": image.encoding}
            if kind == "disparity":
                v = msg.valid_window
                entry.update({"f": msg.f, "t": msg.t, "valid_window": [v.x_offset, v.y_offset, v.width, v.height]})
            summary[kind].append(entry)
    for msg in got["points2"]:
        summary["points2"].append({"stamp_ns": stamp(msg.header), "frame_id": msg.header.frame_id,
                                   "width": msg.width, "fields": [f.name for f in msg.fields]})
    for msg in got["status"]:
        summary["status"].append({"stamp_ns": stamp(msg.header), "iterations": msg.iterations,
                                  "lidar_points_used": msg.lidar_points_used, "status_flags": list(msg.status_flags)})
    for msg in got["diagnostics"]:
        for st in msg.status:
            summary["diagnostics"].append({"level": st.level, "name": st.name, "message": st.message,
                                           "values": {kv.key: kv.value for kv in st.values}})
    summary["log"] = "".join(log)
    summary["exit"] = node.returncode
    json.dump(summary, sys.stdout)


if __name__ == "__main__":
    main()
