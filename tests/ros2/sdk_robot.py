"""A ROS 2 robot written with zenoh-ros2-sdk, an rmw_zenoh peer Phalanx did not write.

Run by tests/ros2/test_independent_peer.py as its own process (the SDK keeps one session per
process). It publishes ``sensor_msgs/msg/LaserScan`` on ``/robot1/scan`` (a scan with one return,
at ``--range`` metres and ``--bearing`` degrees, 10 Hz) and prints every
``geometry_msgs/msg/Twist`` it receives on ``/robot1/cmd_vel`` as a JSON line on stdout, until
SIGINT or ``--duration`` seconds. Message definitions are read from ``--messages`` (the SDK
computes the type hashes from them itself); nothing is downloaded.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading


def main(router_port: int, messages: str, range_m: float, bearing_deg: float, duration_s: float) -> None:
    import numpy as np
    import zenoh_ros2_sdk as sdk

    sdk.get_registry(messages)  # the SDK's registry reads .msg files from here, before any use
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())

    def on_twist(msg) -> None:
        print(json.dumps({"vx": msg.linear.x, "vy": msg.linear.y, "wz": msg.angular.z}), flush=True)

    sub = sdk.ROS2Subscriber(
        "/robot1/cmd_vel", "geometry_msgs/msg/Twist", on_twist, node_name="sdk_robot_cmd", router_port=router_port
    )
    pub = sdk.ROS2Publisher("/robot1/scan", "sensor_msgs/msg/LaserScan", node_name="sdk_robot", router_port=router_port)
    types = pub.session_mgr.store.types
    beams = 360
    ranges = np.full(beams, np.inf, dtype=np.float32)
    ranges[int(round(bearing_deg)) % beams] = range_m
    print(json.dumps({"ready": True, "scan_key": pub.keyexpr, "cmd_key": sub.keyexpr}), flush=True)
    t = 0.0
    while not stop.is_set() and t < duration_s:
        header = types["std_msgs/msg/Header"](
            stamp=types["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int((t % 1) * 1e9)), frame_id="robot1/laser"
        )
        pub.publish(
            header=header,
            angle_min=0.0,
            angle_max=float(2 * math.pi * (beams - 1) / beams),
            angle_increment=float(2 * math.pi / beams),
            time_increment=0.0,
            scan_time=0.1,
            range_min=0.05,
            range_max=12.0,
            ranges=ranges,
            intensities=np.zeros(0, dtype=np.float32),
        )
        stop.wait(0.1)
        t += 0.1
    pub.close()
    sub.close()


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("--router-port", type=int, required=True)
    p.add_argument("--messages", required=True)
    p.add_argument("--range", type=float, default=1.25)
    p.add_argument("--bearing", type=float, default=30.0)
    p.add_argument("--duration", type=float, default=60.0)
    a = p.parse_args()
    main(a.router_port, a.messages, a.range, a.bearing, a.duration)
    sys.exit(0)
