#!/usr/bin/env python3
"""Writes the rosbag2 (MCAP) fixtures of tests/suite/ros_bag.rs with an independent
writer: Foxglove's `mcap` and `mcap-ros2-support` Python packages (pip install mcap
mcap-ros2-support), which serialize ROS 2 messages from their .msg definitions as
rosbag2 does. Nothing here shares code with railcal.

The rig: a 2D lidar (1 deg steps, 10 rev/s, ranges exact to float32) on a rail along
v = (0.05, -0.03, 0.998...) in the lidar frame, a 114 mm ball centred at (40, 600, 60) mm
in the lidar frame at rail 0, and a wall at y = 1500 mm. The truth is in truth.json.

- stop_and_go.mcap: /scan (LaserScan) and /joint_states (JointState, joints "lift" and
  "rail" in metres); 13 stops from 0 to 120 mm, the rail moving 1 s between stops.
- sweep.mcap: /scan and /rail/position (std_msgs/Float64 in mm, no header: stamped by
  the recorder); 0 -> 120 -> 0 mm at 30 mm/s then 120 -> 0 at 15 mm/s, reports at 25 Hz
  that arrive 20 ms late (time offset +0.020 s).
"""
import json
import math
import os

from mcap_ros2.writer import Writer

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


def stop_and_go(path):
    stops = [10.0 * k for k in range(13)]
    with open(path, "wb") as f:
        w = Writer(f)
        scan_schema = w.register_msgdef("sensor_msgs/msg/LaserScan", LASER_SCAN)
        joint_schema = w.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        t, x_prev = 100.0, stops[0]
        for x in stops:
            # Move for 1 s (reports at 20 Hz), then stand while the lidar turns twice.
            for i in range(20):
                xi = x_prev + (x - x_prev) * i / 20
                js = {"header": {"stamp": stamp(t), "frame_id": ""}, "name": ["lift", "rail"],
                      "position": [0.2, xi / 1000.0], "velocity": [], "effort": []}
                w.write_message("/joint_states", joint_schema, js, log_time=round((t + 0.002) * 1e9))
                t += 0.05
            for i in range(6):
                ti = t + 0.05 * i
                js = {"header": {"stamp": stamp(ti), "frame_id": ""}, "name": ["lift", "rail"],
                      "position": [0.2, x / 1000.0], "velocity": [], "effort": []}
                w.write_message("/joint_states", joint_schema, js, log_time=round((ti + 0.002) * 1e9))
            for j in range(2):
                t0 = t + 0.05 + REV_S * j
                msg = laser_scan(t0, lambda _t, x=x: x)
                w.write_message("/scan", scan_schema, msg, log_time=round((t0 + REV_S) * 1e9))
            t += 0.3
            x_prev = x
        w.finish()


def sweep_position(t):
    """0 -> 120 mm at 30 mm/s (4 s), 120 -> 0 at 30 mm/s, then 0 -> 120 at 15 mm/s (8 s)."""
    if t < 4.0:
        return 30.0 * t
    if t < 8.0:
        return 120.0 - 30.0 * (t - 4.0)
    return 15.0 * (t - 8.0)


def sweep(path, offset_s=0.020):
    t_start = 50.0
    duration = 16.0
    with open(path, "wb") as f:
        w = Writer(f)
        scan_schema = w.register_msgdef("sensor_msgs/msg/LaserScan", LASER_SCAN)
        rail_schema = w.register_msgdef("std_msgs/msg/Float64", FLOAT64)
        # Reports at 25 Hz (the reversals at 4 s and 8 s fall on report instants), received
        # offset_s late: the recorder's log time is the only stamp a Float64 has.
        for j in range(round(duration * 25) + 1):
            s = j / 25
            w.write_message("/rail/position", rail_schema, {"data": sweep_position(s)},
                            log_time=round((t_start + s + offset_s) * 1e9))
        for m in range(round((duration - REV_S) / REV_S)):
            t0 = m * REV_S
            msg = laser_scan(t_start + t0, lambda t: sweep_position(t - t_start))
            w.write_message("/scan", scan_schema, msg, log_time=round((t_start + t0 + REV_S) * 1e9))
        w.finish()


if __name__ == "__main__":
    stop_and_go(os.path.join(HERE, "stop_and_go.mcap"))
    sweep(os.path.join(HERE, "sweep.mcap"))
    truth = {"direction": V, "sphere_center_mm": CENTER, "sphere_radius_mm": RADIUS,
             "sweep_time_offset_s": 0.020}
    with open(os.path.join(HERE, "truth.json"), "w") as f:
        json.dump(truth, f, indent=2)
        f.write("\n")
