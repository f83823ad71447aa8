"""Reads a ROS 2 bag written by the ADIS bridge (`--bag`/`--ros2-bag`, MCAP) with rosbags, an
independent ROS 2 bag reader: its own rosbag2 MCAP reader and the ROS 2 Humble message
definitions of its type store decode every message; each schema the bag carries must also
parse as ros2msg. Prints one JSON object: per topic the type and count, the frames seen, and
the first marker pose."""

import json
import sys

from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore, get_types_from_msg


def main():
    store = get_typestore(Stores.ROS2_HUMBLE)
    out = {"topics": {}, "frames": [], "schemas_parsed": 0}
    frames = set()
    with Reader(sys.argv[1]) as r:
        for c in r.connections:
            out["topics"][c.topic] = {"type": c.msgtype, "count": 0}
            if c.msgdef.data:
                get_types_from_msg(c.msgdef.data, c.msgtype)
                out["schemas_parsed"] += 1
        for c, _, raw in r.messages():
            m = store.deserialize_cdr(raw, c.msgtype)
            out["topics"][c.topic]["count"] += 1
            h = getattr(m, "header", None)
            if h is not None:
                frames.add(h.frame_id)
            if c.msgtype == "geometry_msgs/msg/PoseStamped" and "first_pose" not in out:
                p = m.pose.position
                out["first_pose"] = [p.x, p.y, p.z]
            if c.msgtype == "tf2_msgs/msg/TFMessage":
                for t in m.transforms:
                    frames.add(t.child_frame_id)
    out["frames"] = sorted(frames)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
