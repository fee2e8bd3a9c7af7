"""Read a rosbag2 folder with Python `rosbags` (independent of graft): per topic its type and
message count, and for stereo_msgs/DisparityImage each message's f, t and image size.

usage: read_rosbag2.py FOLDER   (prints JSON)
"""

import json
import sys

from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore


def main():
    ts = get_typestore(Stores.ROS2_HUMBLE)
    out = {"topics": {}, "disparity": []}
    with Reader(sys.argv[1]) as reader:
        for c in reader.connections:
            out["topics"][c.topic] = {"type": c.msgtype, "count": c.msgcount}
        for conn, _, raw in reader.messages():
            if conn.msgtype == "stereo_msgs/msg/DisparityImage":
                m = ts.deserialize_cdr(raw, conn.msgtype)
                out["disparity"].append({"f": m.f, "t": m.t, "width": m.image.width, "height": m.image.height,
                                         "encoding": m.image.encoding})
    print(json.dumps(out))


if __name__ == "__main__":
    main()
