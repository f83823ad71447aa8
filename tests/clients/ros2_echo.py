"""Cyclone DDS (PyPI `cyclonedds`) subscribing to one marker's pose with the ROS 2 wire names
(tests/clients/ros2_check.py's types): prints the first N poses as one JSON object."""

import argparse
import json
import time

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from ros2_check import PoseStamped


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--marker", type=int, default=1)
    ap.add_argument("--count", type=int, default=5)
    ap.add_argument("--timeout", type=float, default=15.0)
    a = ap.parse_args()
    dp = DomainParticipant(a.domain)
    qos = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1))
    r = DataReader(dp, Topic(dp, f"rt/adis/marker_{a.marker}/pose", PoseStamped), qos)
    poses = []
    deadline = time.monotonic() + a.timeout
    while len(poses) < a.count and time.monotonic() < deadline:
        for s in r.take(N=8):
            p = s.pose.position
            poses.append({"frame": s.header.frame_id, "xyz": [p.x, p.y, p.z]})
        time.sleep(0.01)
    print(json.dumps({"poses": poses}))


if __name__ == "__main__":
    main()
