"""A latency probe node: publishes states, times the thrust commands that answer them.

Run as ``python -m c3d_asv.ros.probe --count N --rate HZ --out FILE.json`` against a master
with a backseat in ``event`` mode. For each state it publishes (nav_msgs/Odometry stamped
with the wall clock just before publishing) it waits for one message on each thrust topic
and records ``max(arrival_left, arrival_right) - stamp`` (ms): the state-to-command latency
across the two processes, including (de)serialisation, loopback TCP and the controller's
``command``. The states hover near the goal with small random motion so the controller runs
its normal path. Writes ``{"latency_ms": [...], "lost": n, "sent": n}``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import threading
import time

import numpy as np

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run the probe (see the module docstring); returns the exit code."""
    p = argparse.ArgumentParser(prog="c3d_asv.ros.probe")
    p.add_argument("--count", type=int, default=300)
    p.add_argument("--rate", type=float, default=10.0)
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--goal", nargs=3, type=float, default=(0.0, 0.0, 0.0), metavar=("X", "Y", "PSI_RAD"))
    p.add_argument("--out", required=True)
    p.add_argument("--connect-timeout", type=float, default=20.0)
    args = p.parse_args(argv)

    from c3d_asv.io import atomic_write_json
    from c3d_asv.ros.config import Topics
    from c3d_asv.ros.convert import quaternion_from_yaw, world_from_body
    from c3d_asv.ros.runtime import init_node, require_ros

    rospy = require_ros()
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Float32

    topics = Topics()
    init_node("c3d_probe", sim_time=False, timeout_s=10.0)
    lock = threading.Lock()
    got: dict[str, float] = {}
    both = threading.Event()

    def on_cmd(side: str):
        def cb(_msg) -> None:
            t = time.time()
            with lock:
                if side not in got:
                    got[side] = t
                if len(got) == 2:
                    both.set()
        return cb

    pub = rospy.Publisher(topics.odom, Odometry, queue_size=1, tcp_nodelay=True)
    s_left = rospy.Subscriber(topics.left_cmd, Float32, on_cmd("left"), queue_size=10, tcp_nodelay=True)
    s_right = rospy.Subscriber(topics.right_cmd, Float32, on_cmd("right"), queue_size=10, tcp_nodelay=True)
    deadline = time.monotonic() + args.connect_timeout
    while time.monotonic() < deadline and not rospy.is_shutdown():
        if pub.get_num_connections() >= 1 and s_left.get_num_connections() >= 1 and s_right.get_num_connections() >= 1:
            break
        time.sleep(0.02)
    else:
        print("probe: backseat did not connect", file=sys.stderr)
        return 1
    time.sleep(0.2)

    rng = np.random.default_rng(0)
    gx, gy, gpsi = args.goal
    period = 1.0 / args.rate
    latencies: list[float] = []
    lost = 0
    t_next = time.monotonic()
    for i in range(args.count + args.warmup):
        t_next += period
        x, y = gx + rng.normal(0, 0.5), gy + rng.normal(0, 0.5)
        psi = gpsi + rng.normal(0, 0.1)
        u, v, r = rng.normal(0, 0.1), rng.normal(0, 0.05), rng.normal(0, 0.02)
        m = Odometry()
        m.header.frame_id = "map"
        m.pose.pose.position.x, m.pose.pose.position.y = x, y
        qx, qy, qz, qw = quaternion_from_yaw(psi)
        o = m.pose.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        m.twist.twist.linear.x, m.twist.twist.linear.y = world_from_body(u, v, psi)
        m.twist.twist.angular.z = r
        with lock:
            got.clear()
            both.clear()
        sent = time.time()
        m.header.stamp = rospy.Time.from_sec(sent)
        pub.publish(m)
        ok = both.wait(timeout=0.9 * period)
        if i >= args.warmup:
            if ok:
                with lock:
                    latencies.append(1e3 * (max(got.values()) - sent))
            else:
                lost += 1
        delay = t_next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        if rospy.is_shutdown():
            break
    atomic_write_json(args.out, {"latency_ms": latencies, "lost": lost, "sent": args.count})
    rospy.signal_shutdown("done")
    return 0 if latencies and math.isfinite(latencies[0]) else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
