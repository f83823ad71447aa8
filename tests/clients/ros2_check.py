"""An independent ROS 2 peer of the ADIS bridge: Eclipse Cyclone DDS (PyPI `cyclonedds`),
with the ROS 2 wire names and types (rt/..., pkg::msg::dds_::Type_), no ROS installation.

It subscribes to a marker's pose, a drone's odometry, battery, state and /tf, compares the
poses with the simulator's ground truth (its truth port, docs/protocol/sim.md), then sends
`takeoff` on the drone's command topic and a set-point on its setpoint topic, and waits for the
simulated drone to get there. Prints one JSON object with what it saw; exits 0 if it ran.

Latency: each sample's reception time minus its DDS source timestamp, which the bridge sets
to the fix's arrival on the ADIS link.
"""

import argparse
import json
import math
import socket
import sys
import threading
import time
from dataclasses import dataclass

from cyclonedds.core import Listener, Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float32, float64, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header
    pose: Pose


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose
    covariance: array[float64, 36]


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist
    covariance: array[float64, 36]


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header
    child_frame_id: str
    pose: PoseWithCovariance
    twist: TwistWithCovariance


@dataclass
class BatteryState(IdlStruct, typename="sensor_msgs::msg::dds_::BatteryState_"):
    header: Header
    voltage: float32
    temperature: float32
    current: float32
    charge: float32
    capacity: float32
    design_capacity: float32
    percentage: float32
    power_supply_status: uint8
    power_supply_health: uint8
    power_supply_technology: uint8
    present: bool
    cell_voltage: sequence[float32]
    cell_temperature: sequence[float32]
    location: str
    serial_number: str


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str


@dataclass
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3
    rotation: Quaternion


@dataclass
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header
    child_frame_id: str
    transform: Transform


@dataclass
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped]


class Truth:
    """The simulated drone's ground truth stream (JSON datagrams at 100 Hz)."""

    def __init__(self, addr):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(0.2)
        self.addr = addr
        self.latest = None
        self.lock = threading.Lock()
        self.stop = False
        threading.Thread(target=self.run, daemon=True).start()

    def run(self):
        last_hello = 0.0
        while not self.stop:
            if time.monotonic() - last_hello > 1.0:
                self.sock.sendto(b"hi", self.addr)
                last_hello = time.monotonic()
            try:
                b, _ = self.sock.recvfrom(4096)
            except socket.timeout:
                continue
            t = json.loads(b)
            with self.lock:
                self.latest = t["position_world_m"]

    def get(self):
        with self.lock:
            return self.latest


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--truth", required=True, help="HOST:PORT of the drone's truth stream")
    ap.add_argument("--drone", type=int, default=1)
    ap.add_argument("--marker", type=int, default=1)
    ap.add_argument("--setpoint", type=float, nargs=3, required=True)
    ap.add_argument("--timeout", type=float, default=40.0)
    a = ap.parse_args()
    host, port = a.truth.rsplit(":", 1)
    truth = Truth((host, int(port)))
    deadline = time.monotonic() + a.timeout

    dp = DomainParticipant(a.domain)
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1))
    # ROS 2 writes plain CDR (XCDR1): say so, as rmw_cyclonedds_cpp does.
    reliable = Qos(
        Policy.Reliability.Reliable(max_blocking_time=1_000_000_000),
        Policy.History.KeepLast(10),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    )
    d = f"rt/adis/drone_{a.drone}"
    lock = threading.Lock()
    seen = {"pose": [], "odom": [], "battery": [], "state": [], "tf": []}
    latency_ns = []

    def listener(kind):
        def on_data(reader):
            now = time.time_ns()
            for s in reader.take(N=32):
                with lock:
                    if kind == "pose":
                        latency_ns.append(now - s.sample_info.source_timestamp)
                        t = truth.get()
                        seen["pose"].append((s, t))
                    else:
                        seen[kind].append(s)

        return Listener(on_data_available=on_data)

    readers = [
        DataReader(dp, Topic(dp, f"rt/adis/marker_{a.marker}/pose", PoseStamped), best_effort, listener("pose")),
        DataReader(dp, Topic(dp, f"{d}/odom", Odometry), best_effort, listener("odom")),
        DataReader(dp, Topic(dp, f"{d}/battery", BatteryState), best_effort, listener("battery")),
        DataReader(dp, Topic(dp, f"{d}/state", String), best_effort, listener("state")),
        DataReader(dp, Topic(dp, "rt/tf", TFMessage), best_effort, listener("tf")),
    ]
    cmd = DataWriter(dp, Topic(dp, f"{d}/command", String), reliable)
    sp = DataWriter(dp, Topic(dp, f"{d}/setpoint", PoseStamped), reliable)

    def count(k):
        with lock:
            return len(seen[k])

    def last_state():
        with lock:
            return seen["state"][-1].data if seen["state"] else ""

    out = {"ok": False}
    # 1. Every stream arrives.
    while time.monotonic() < deadline and not all(count(k) > 3 for k in seen):
        time.sleep(0.05)
    out["streams"] = {k: count(k) for k in seen}
    # Poses against the truth, on the ground.
    with lock:
        pairs = [(s, t) for s, t in seen["pose"] if t is not None]
    out["ground_pose_err_m"] = max(
        (math.dist([s.pose.position.x, s.pose.position.y], t[:2]) for s, t in pairs), default=None
    )
    with lock:
        s0 = seen["pose"][-1][0] if seen["pose"] else None
        o0 = seen["odom"][-1] if seen["odom"] else None
        b0 = seen["battery"][-1] if seen["battery"] else None
    if s0:
        out["pose_frame"] = s0.header.frame_id
        out["pose_stamp_s"] = s0.header.stamp.sec + s0.header.stamp.nanosec * 1e-9
    if o0:
        out["odom_frame"] = o0.header.frame_id
        t = truth.get()
        p = o0.pose.pose.position
        out["odom_err_m"] = math.dist([p.x, p.y, p.z], t) if t else None
    if b0:
        out["battery"] = b0.percentage
    with lock:
        out["tf"] = sorted({(x.header.frame_id, x.child_frame_id) for m in seen["tf"] for x in m.transforms})
    out["state_before"] = last_state()

    # 2. Take off, from ROS.
    sent_takeoff = time.monotonic()
    while time.monotonic() < deadline and "phase=flying" not in last_state():
        if time.monotonic() - sent_takeoff > 0:
            cmd.write(String(data="takeoff"))
            sent_takeoff = time.monotonic() + 2.0
        time.sleep(0.05)
    out["state_flying"] = last_state()
    # The drone's position controller, from ROS too (without one it hovers where it is).
    while time.monotonic() < deadline and "controller=hover" not in last_state():
        cmd.write(String(data="start hover"))
        time.sleep(0.5)
    out["state_controller"] = last_state()

    # 3. A set-point, from ROS; the drone flies there.
    x, y, z = a.setpoint
    msg = PoseStamped(
        header=Header(stamp=Time(sec=0, nanosec=0), frame_id="world"),
        pose=Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
    )
    sp.write(msg)
    reached_at = None
    best = None
    while time.monotonic() < deadline:
        t = truth.get()
        if t is not None:
            e = math.dist(t, [x, y, z])
            best = e if best is None else min(best, e)
            if e < 0.15:
                reached_at = reached_at or time.monotonic()
                if time.monotonic() - reached_at > 1.0:
                    break
            else:
                reached_at = None
        time.sleep(0.02)
    out["setpoint_err_m"] = best
    out["setpoint_reached"] = reached_at is not None
    # Poses against the truth while hovering there (the marker 1 m up: eq. 8 with altitude).
    with lock:
        recent = [(s, t) for s, t in seen["pose"][-30:] if t is not None]
    out["hover_pose_err_m"] = max(
        (math.dist([s.pose.position.x, s.pose.position.y, s.pose.position.z], t) for s, t in recent),
        default=None,
    )
    cmd.write(String(data="land"))
    cmd.write(String(data="jump"))  # refused by the bridge, never sent
    time.sleep(0.5)
    lat = sorted(latency_ns)
    if lat:
        out["latency_ms"] = {
            "n": len(lat),
            "p50": lat[len(lat) // 2] / 1e6,
            "p99": lat[min(len(lat) - 1, int(len(lat) * 0.99))] / 1e6,
            "max": lat[-1] / 1e6,
        }
    out["streams"] = {k: count(k) for k in seen}
    out["ok"] = True
    truth.stop = True
    print(json.dumps(out))
    sys.stdout.flush()
    del readers


if __name__ == "__main__":
    main()
