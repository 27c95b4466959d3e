#!/usr/bin/env python3
"""Writes the rosbag2 fixtures of tests/suite/ros_bag.rs with writers independent of
railcal, from one list of messages per rig:

- Foxglove's `mcap` and `mcap-ros2-support` (pip install mcap mcap-ros2-support), which
  serialize ROS 2 messages from their .msg definitions as rosbag2 does: the single MCAP
  files stop_and_go.mcap and sweep.mcap;
- Ternaris' `rosbags` (pip install rosbags), which writes rosbag2 bag folders
  (metadata.yaml and the storage file) in sqlite3 and MCAP storage:
  stop_and_go_db3/ (sqlite3, as `ros2 bag record -s sqlite3` before ROS 2 Iron) and
  sweep_db3/ (sqlite3, each message zstd-compressed, as `--compression-mode message
  --compression-format zstd`).

Nothing here shares code with railcal. Both writers get the same messages and log times,
so a bag of one rig imports to the same session whichever file it is read from.

The rig: a 2D lidar (1 deg steps, 10 rev/s, ranges exact to float32) on a rail along
v = (0.05, -0.03, 0.998...) in the lidar frame, a 114 mm ball centred at (40, 600, 60) mm
in the lidar frame at rail 0, and a wall at y = 1500 mm. The truth is in truth.json.

- stop_and_go: /scan (LaserScan) and /joint_states (JointState, joints "lift" and "rail"
  in metres); 13 stops from 0 to 120 mm, the rail moving 1 s between stops.
- sweep: /scan and /rail/position (std_msgs/Float64 in mm, no header: stamped by the
  recorder); 0 -> 120 -> 0 mm at 30 mm/s then 120 -> 0 at 15 mm/s, reports at 25 Hz that
  arrive 20 ms late (time offset +0.020 s).
"""
import json
import math
import os
import shutil

import numpy as np
from mcap_ros2.writer import Writer
from rosbags.rosbag2 import CompressionFormat, CompressionMode
from rosbags.rosbag2 import Writer as Rosbag2Writer
from rosbags.typesys import Stores, get_typestore

HERE = os.path.dirname(os.path.abspath(__file__))
V = [0.05, -0.03]
V.append(math.sqrt(1 - V[0] ** 2 - V[1] ** 2))
CENTER = [40.0, 600.0, 60.0]
RADIUS = 114.0
WALL_Y = 1500.0
STEP_DEG = 1.0
RAYS = 360
REV_S = 0.1

TIME_DEF = "int32 sec\nuint32 nanosec\n"
HEADER_DEF = "builtin_interfaces/Time stamp\nstring frame_id\n"
SEP = "=" * 80 + "\n"
LASER_SCAN = (
    "std_msgs/Header header\nfloat32 angle_min\nfloat32 angle_max\nfloat32 angle_increment\n"
    "float32 time_increment\nfloat32 scan_time\nfloat32 range_min\nfloat32 range_max\n"
    "float32[] ranges\nfloat32[] intensities\n"
    + SEP + "MSG: std_msgs/Header\n" + HEADER_DEF
    + SEP + "MSG: builtin_interfaces/Time\n" + TIME_DEF
)
JOINT_STATE = (
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
    "float64[] effort\n"
    + SEP + "MSG: std_msgs/Header\n" + HEADER_DEF
    + SEP + "MSG: builtin_interfaces/Time\n" + TIME_DEF
)
FLOAT64 = "float64 data\n"
LASER_SCAN_TYPE = "sensor_msgs/msg/LaserScan"
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
FLOAT64_TYPE = "std_msgs/msg/Float64"


def stamp(t):
    ns = round(t * 1e9)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def cast(origin, theta):
    """Range (mm) of the beam at angle theta from origin: the ball, else the wall, else 0."""
    u = (math.cos(theta), math.sin(theta), 0.0)
    oc = [origin[i] - CENTER[i] for i in range(3)]
    b = sum(oc[i] * u[i] for i in range(3))
    c = sum(x * x for x in oc) - RADIUS ** 2
    disc = b * b - c
    if disc >= 0:
        t = -b - math.sqrt(disc)
        if t > 0:
            return t
    if u[1] > 1e-9:
        return (WALL_Y - origin[1]) / u[1]
    return 0.0


def laser_scan(t0, rail_mm_at):
    """One revolution starting at t0; rail_mm_at(t) is the true rail position."""
    dt = REV_S / RAYS
    ranges = []
    for i in range(RAYS):
        d = rail_mm_at(t0 + i * dt)
        origin = [d * V[0], d * V[1], d * V[2]]
        r = cast(origin, math.radians(i * STEP_DEG))
        ranges.append(r / 1000.0 if 70 <= r <= 8000 else 0.0)
    return {
        "header": {"stamp": stamp(t0), "frame_id": "laser"},
        "angle_min": 0.0,
        "angle_max": math.radians((RAYS - 1) * STEP_DEG),
        "angle_increment": math.radians(STEP_DEG),
        "time_increment": dt,
        "scan_time": REV_S,
        "range_min": 0.07,
        "range_max": 8.0,
        "ranges": ranges,
        "intensities": [100.0 if r > 0 else 0.0 for r in ranges],
    }


def joint_state(t, x):
    return {"header": {"stamp": stamp(t), "frame_id": ""}, "name": ["lift", "rail"],
            "position": [0.2, x / 1000.0], "velocity": [], "effort": []}


def stop_and_go():
    """The stop-and-go rig's messages: (topic, type, message, log time in ns)."""
    stops = [10.0 * k for k in range(13)]
    messages = []
    t, x_prev = 100.0, stops[0]
    for x in stops:
        # Move for 1 s (reports at 20 Hz), then stand while the lidar turns twice.
        for i in range(20):
            xi = x_prev + (x - x_prev) * i / 20
            messages.append(("/joint_states", JOINT_STATE_TYPE, joint_state(t, xi),
                             round((t + 0.002) * 1e9)))
            t += 0.05
        for i in range(6):
            ti = t + 0.05 * i
            messages.append(("/joint_states", JOINT_STATE_TYPE, joint_state(ti, x),
                             round((ti + 0.002) * 1e9)))
        for j in range(2):
            t0 = t + 0.05 + REV_S * j
            msg = laser_scan(t0, lambda _t, x=x: x)
            messages.append(("/scan", LASER_SCAN_TYPE, msg, round((t0 + REV_S) * 1e9)))
        t += 0.3
        x_prev = x
    return messages


def sweep_position(t):
    """0 -> 120 mm at 30 mm/s (4 s), 120 -> 0 at 30 mm/s, then 0 -> 120 at 15 mm/s (8 s)."""
    if t < 4.0:
        return 30.0 * t
    if t < 8.0:
        return 120.0 - 30.0 * (t - 4.0)
    return 15.0 * (t - 8.0)


def sweep(offset_s=0.020):
    """The sweeping rig's messages: (topic, type, message, log time in ns)."""
    t_start = 50.0
    duration = 16.0
    messages = []
    # Reports at 25 Hz (the reversals at 4 s and 8 s fall on report instants), received
    # offset_s late: the recorder's log time is the only stamp a Float64 has.
    for j in range(round(duration * 25) + 1):
        s = j / 25
        messages.append(("/rail/position", FLOAT64_TYPE, {"data": sweep_position(s)},
                         round((t_start + s + offset_s) * 1e9)))
    for m in range(round((duration - REV_S) / REV_S)):
        t0 = m * REV_S
        msg = laser_scan(t_start + t0, lambda t: sweep_position(t - t_start))
        messages.append(("/scan", LASER_SCAN_TYPE, msg, round((t_start + t0 + REV_S) * 1e9)))
    return messages


DEFINITIONS = {}


def write_foxglove(path, messages):
    """One MCAP file by Foxglove's writer, messages in the order given."""
    present = {msgtype for _, msgtype, _, _ in messages}
    with open(path, "wb") as f:
        w = Writer(f)
        # Schemas first, in the order of DEFINITIONS.
        schemas = {t: w.register_msgdef(t, d) for t, d in DEFINITIONS.items() if t in present}
        for topic, msgtype, msg, log_time in messages:
            w.write_message(topic, schemas[msgtype], msg, log_time=log_time)
        w.finish()


TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)


def to_rosbags(msgtype, d):
    """A message dict as a rosbags message object."""
    types = TYPESTORE.types
    if msgtype == FLOAT64_TYPE:
        return types[msgtype](data=d["data"])
    header = types["std_msgs/msg/Header"](
        stamp=types["builtin_interfaces/msg/Time"](**d["header"]["stamp"]),
        frame_id=d["header"]["frame_id"])
    if msgtype == JOINT_STATE_TYPE:
        return types[msgtype](header=header, name=d["name"],
                              **{k: np.array(d[k], dtype=np.float64)
                                 for k in ("position", "velocity", "effort")})
    fields = {k: v for k, v in d.items() if k != "header"}
    for k in ("ranges", "intensities"):
        fields[k] = np.array(fields[k], dtype=np.float32)
    return types[msgtype](header=header, **fields)


def write_rosbags(folder, messages, message_compression=False):
    """A rosbag2 bag folder in sqlite3 storage by rosbags' writer, messages in the order
    given; with message_compression each message's data is zstd-compressed."""
    shutil.rmtree(folder, ignore_errors=True)
    w = Rosbag2Writer(folder, version=9)
    if message_compression:
        w.set_compression(CompressionMode.MESSAGE, CompressionFormat.ZSTD)
    with w:
        connections = {}
        for topic, msgtype, msg, log_time in messages:
            if topic not in connections:
                connections[topic] = w.add_connection(topic, msgtype, typestore=TYPESTORE)
            data = TYPESTORE.serialize_cdr(to_rosbags(msgtype, msg), msgtype)
            w.write(connections[topic], log_time, data)


if __name__ == "__main__":
    DEFINITIONS.update({LASER_SCAN_TYPE: LASER_SCAN, JOINT_STATE_TYPE: JOINT_STATE,
                        FLOAT64_TYPE: FLOAT64})
    rigs = {"stop_and_go": stop_and_go(), "sweep": sweep()}
    for name, messages in rigs.items():
        write_foxglove(os.path.join(HERE, f"{name}.mcap"), messages)
    write_rosbags(os.path.join(HERE, "stop_and_go_db3"), rigs["stop_and_go"])
    write_rosbags(os.path.join(HERE, "sweep_db3"), rigs["sweep"], message_compression=True)
    truth = {"direction": V, "sphere_center_mm": CENTER, "sphere_radius_mm": RADIUS,
             "sweep_time_offset_s": 0.020}
    with open(os.path.join(HERE, "truth.json"), "w") as f:
        json.dump(truth, f, indent=2)
        f.write("\n")
