"""A latency probe node: publishes states, times the thrust commands that answer them.

Run as ``python -m c3d_asv.ros.probe --count N --rate HZ --out FILE.json`` against a master
with a backseat in ``event`` mode. The states come from the scenario's simulator, closed
on the commands the backseat returns (a small frontseat in wall time), so the controller and
its detector see a physically consistent vessel. For each state it publishes
(nav_msgs/Odometry stamped with the wall clock just before publishing) it waits for one
message on each thrust topic and records ``max(arrival_left, arrival_right) - stamp`` (ms):
the state-to-command latency across the two processes, including (de)serialisation, loopback
TCP and the controller's ``command``. It waits up to ``--answer-timeout`` (default 0.5 s, the
fail-safe's timeout) for an answer, so that a late answer is timed as what it is rather than
taken for the answer to the next state; a state unanswered by then counts as ``lost``. The
next state follows one period after the previous one (at once after an overrun: no burst).
The state is published synchronously, as the frontseat does
(:func:`~c3d_asv.ros.runtime.sync_publisher`). Writes ``{"latency_ms": [...], "lost": n, "sent": n, "answer_timeout_s": s, "supervisor_states": [...],
"event_counts": {...}, "failsafe_reason": ...}`` (the last two from the backseat's status).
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
    p.add_argument("--scenario", default="nominal", help="scenario whose simulator produces the states")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.add_argument("--connect-timeout", type=float, default=20.0)
    p.add_argument("--answer-timeout", type=float, default=0.5,
                   help="s to wait for both commands before a state counts as lost (default: the fail-safe's 0.5 s)")
    args = p.parse_args(argv)
    if not args.answer_timeout > 0:
        p.error(f"--answer-timeout must be > 0 s, got {args.answer_timeout!r}")

    from c3d_asv.io import atomic_write_json
    from c3d_asv.ros.config import Topics
    from c3d_asv.ros.convert import quaternion_from_yaw, world_from_body
    from c3d_asv.ros.runtime import init_node, require_ros, sync_publisher

    rospy = require_ros()
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Float32, String

    topics = Topics()
    init_node("c3d_probe", sim_time=False, timeout_s=10.0)
    lock = threading.Lock()
    got: dict[str, float] = {}
    values: dict[str, float] = {"left": 0.0, "right": 0.0}
    both = threading.Event()

    def on_cmd(side: str):
        def cb(msg) -> None:
            t = time.time()
            with lock:
                if side not in got:
                    got[side] = t
                    values[side] = float(msg.data)
                if len(got) == 2:
                    both.set()
        return cb

    states_seen: list[str] = []
    last_status: dict = {}

    def on_status(msg) -> None:
        st = json.loads(msg.data)
        with lock:
            last_status.clear()
            last_status.update(st)
            state = st.get("supervisor_state")
            if state is not None and (not states_seen or states_seen[-1] != state):
                states_seen.append(state)

    rospy.Subscriber(topics.status, String, on_status, queue_size=10)
    pub = sync_publisher(topics.odom, data_class=Odometry)  # as the frontseat: the state leaves in this thread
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

    from c3d_asv.experiments.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    plant = scenario.make_plant()
    obs = plant.reset(seed=args.seed, initial_pose=scenario.initial_pose)
    command = np.zeros(2)
    period = 1.0 / args.rate
    latencies: list[float] = []
    lost = 0
    t_next = time.monotonic()
    for i in range(args.count + args.warmup):
        t_next += period
        eta, nu = obs.eta, obs.nu
        m = Odometry()
        m.header.frame_id = "map"
        m.pose.pose.position.x, m.pose.pose.position.y = float(eta[0]), float(eta[1])
        qx, qy, qz, qw = quaternion_from_yaw(float(eta[2]))
        o = m.pose.pose.orientation
        o.x, o.y, o.z, o.w = qx, qy, qz, qw
        m.twist.twist.linear.x, m.twist.twist.linear.y = world_from_body(float(nu[0]), float(nu[1]), float(eta[2]))
        m.twist.twist.angular.z = float(nu[2])
        with lock:
            got.clear()
            both.clear()
        sent = time.time()
        m.header.stamp = rospy.Time.from_sec(sent)
        pub.publish(m)
        # a late answer is waited for (and timed), so that it cannot be taken for the next state's
        ok = both.wait(timeout=args.answer_timeout)
        if ok:
            with lock:
                command = np.array([values["left"], values["right"]])
                arrival = max(got.values())
            if i >= args.warmup:
                latencies.append(1e3 * (arrival - sent))
        elif i >= args.warmup:
            lost += 1
        obs = plant.step(np.clip(command, -1.0, 1.0) if np.all(np.isfinite(command)) else np.zeros(2))
        delay = t_next - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:  # after an overrun (a late answer): the next state at once, then the normal spacing, no burst
            t_next = time.monotonic()
        if rospy.is_shutdown():
            break
    time.sleep(0.6)  # one more status
    with lock:
        report = {"latency_ms": latencies, "lost": lost, "sent": args.count, "answer_timeout_s": args.answer_timeout,
                  "supervisor_states": list(states_seen),
                  "event_counts": last_status.get("event_counts", {}), "failsafe_reason": last_status.get("failsafe_reason")}
    atomic_write_json(args.out, report)
    rospy.signal_shutdown("done")
    return 0 if latencies and math.isfinite(latencies[0]) else 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
