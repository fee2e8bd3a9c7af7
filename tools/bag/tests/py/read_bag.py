"""Decode every message of an MCAP file with the Python `mcap` + `mcap-ros2-support` readers
(independent of graft's Rust code) and print a JSON summary; the disparity maps of
/graft/disparity are written raw (little-endian float32) into OUT_DIR for the Rust test to
compare, and so are the images of /graft/depth and /graft/confidence. Exits non-zero if any
message fails to decode.

usage: read_bag.py BAG OUT_DIR
"""

import json
import os
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def stamp(header):
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def main():
    path, out_dir = sys.argv[1], sys.argv[2]
    os.makedirs(out_dir, exist_ok=True)
    topics = {}
    disparity = []
    status = []
    points = []
    infos = {}
    images = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, msg in reader.iter_decoded_messages():
            entry = topics.setdefault(channel.topic, {"type": schema.name, "count": 0})
            entry["count"] += 1
            if schema.name == "stereo_msgs/msg/DisparityImage":
                name = f"disparity_{len(disparity):04d}.f32"
                with open(os.path.join(out_dir, name), "wb") as raw:
                    raw.write(bytes(msg.image.data))
                w = msg.valid_window
                disparity.append({
                    "file": name,
                    "stamp_ns": stamp(msg.header),
                    "frame_id": msg.header.frame_id,
                    "width": msg.image.width,
                    "height": msg.image.height,
                    "encoding": msg.image.encoding,
                    "step": msg.image.step,
                    "f": msg.f,
                    "t": msg.t,
                    "valid_window": [w.x_offset, w.y_offset, w.width, w.height],
                    "min_disparity": msg.min_disparity,
                    "max_disparity": msg.max_disparity,
                    "delta_d": msg.delta_d,
                })
            elif schema.name == "graft_msgs/msg/Status":
                status.append({
                    "stamp_ns": stamp(msg.header),
                    "frame_id": msg.frame_id,
                    "iterations": msg.iterations,
                    "status_bits": msg.status_bits,
                    "status_flags": list(msg.status_flags),
                    "deadline_held": bool(msg.deadline_held),
                    "guidance": msg.guidance,
                    "lidar_points_used": msg.lidar_points_used,
                    "total_us": msg.total_us,
                    "latency_us": msg.latency_us,
                    "registration": msg.registration,
                    "registration_score": msg.registration_score,
                    "registration_alternative_score": msg.registration_alternative_score,
                    "registration_shift_px": [msg.registration_shift_x_px, msg.registration_shift_y_px],
                })
            elif schema.name == "sensor_msgs/msg/PointCloud2":
                points.append({
                    "topic": channel.topic,
                    "stamp_ns": stamp(msg.header),
                    "width": msg.width,
                    "height": msg.height,
                    "fields": [(fl.name, fl.offset, fl.datatype, fl.count) for fl in msg.fields],
                    "point_step": msg.point_step,
                    "bytes": len(msg.data),
                })
            elif schema.name == "sensor_msgs/msg/CameraInfo":
                infos[channel.topic] = {"p": list(msg.p), "r": list(msg.r), "width": msg.width,
                                        "height": msg.height, "frame_id": msg.header.frame_id}
            elif schema.name == "sensor_msgs/msg/Image":
                entry = {"stamp_ns": stamp(msg.header), "frame_id": msg.header.frame_id,
                         "encoding": msg.encoding, "width": msg.width, "height": msg.height,
                         "step": msg.step, "bytes": len(msg.data)}
                if channel.topic.startswith("/graft/"):
                    # graftd's float images (depth, confidence): raw for the Rust test.
                    kind = channel.topic.rsplit("/", 1)[1]
                    entry["file"] = f"{kind}_{len(images.get(channel.topic, [])):04d}.f32"
                    with open(os.path.join(out_dir, entry["file"]), "wb") as raw:
                        raw.write(bytes(msg.data))
                images.setdefault(channel.topic, []).append(entry)
    json.dump({"topics": topics, "disparity": disparity, "status": status, "points": points,
               "camera_info": infos, "images": images}, sys.stdout)


if __name__ == "__main__":
    main()
