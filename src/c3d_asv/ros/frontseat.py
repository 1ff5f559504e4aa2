"""The frontseat: the project's simulator behind VRX's ROS 1 topics.

Per control period ``dt`` of the scenario (in simulated time; ``speed`` simulated seconds per
wall second):

1. publish ``/clock`` (with ``sim_time``), the measured state as nav_msgs/Odometry on the
   state topic (only when a sensor produced a new sample: a sensor drop-out stops the
   stream), and the true state on the truth topic;
2. wait until the period has passed on the wall clock;
3. apply the latest port / starboard commands (a command older than ``cmd_timeout_s``
   simulated seconds is taken as 0, as VRX's thrust plugin does) for one period
   (``Simulator.step``).

Timing of commands. The simulator integrates one period at a time when the period has
passed, with the latest command received by then: a command that arrives during
``[t_k, t_k+1)`` acts from ``t_k`` (VRX applies it at its next physics step, a few ms later),
so an event-driven backseat answering within a few ms is modelled without that delay, and a
timer-driven one with up to one period less delay than it really has.

With ``publish_gps_imu`` the measured state is also published as a GPS fix (latitude and
longitude of the measured position around ``gps_datum``, the exact inverse of the backseat's
projection, :mod:`c3d_asv.ros.gpsimu`), a GPS velocity (ENU) and an IMU (heading quaternion,
yaw rate), with the Odometry's stamp.

The measured state is what the scenario's sensors give (noise, rates, faults); its stamp is
the newer of the pose and velocity sample times. The linear twist is published in the world
frame by default (as VRX's p3d), rotated from the measured body velocity with the measured
heading so that the backseat recovers the measured body velocity exactly. Timed changes
happen as in the scenario. The scenario's goal is published latched on the goal topic.

With ``log_path`` the run is written (atomically, NumPy ``.npz``) when the node stops:
``t`` (K+1,) simulated s, ``stamp_ns`` (K+1,) the ROS time of each step (int64 ns; on the wall
clock it moves with overruns), ``true_eta``, ``true_nu``, ``meas_eta``, ``meas_nu`` (K+1, 3), ``commands``
(K+1, 2; the command applied from ``t[k]``, the last row zero), ``command_age_s`` (K+1, 2),
``published`` (K+1,) bool and ``late_steps`` (wall-clock overruns).
"""

from __future__ import annotations

import math
import threading
import time
from pathlib import Path

import numpy as np

from c3d_asv.ros.config import FrontseatConfig

__all__ = ["run_frontseat", "ros_time_ns"]


def ros_time_ns(*, epoch_ns: int, t: float) -> tuple[int, int]:
    """``(secs, nsecs)`` of simulated time ``t`` (s) after ``epoch_ns`` (integer ns), exact to 1 ns.

    Examples
    --------
    >>> ros_time_ns(epoch_ns=1_000_000_000_000, t=0.3)
    (1000, 300000000)
    """
    ns = int(epoch_ns) + int(round(t * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def run_frontseat(scenario, config: FrontseatConfig, *, seed: int, log_path: str | Path | None = None,
                  master_timeout_s: float = 10.0) -> int:
    """Run the simulated vessel as a ROS node until the duration ends or ROS shuts down.

    Parameters
    ----------
    scenario : Scenario
        From :func:`c3d_asv.experiments.scenario.load_scenario`; its plant is built with
        ``make_plant()`` (noise, changes and faults included).
    config : FrontseatConfig
        Topics, speed, time source, command timeout.
    seed : int
        Seeds the simulator (noise, gusts).
    log_path : path, optional
        Where to write the run log (``.npz``).
    master_timeout_s : float
        How long to wait for the ROS master, s.

    Returns
    -------
    int
        0 when the duration was completed, 130 when interrupted first.
    """
    from c3d_asv.ros.runtime import init_node, require_ros, sync_publisher

    rospy = require_ros()
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float32

    from c3d_asv.ros.convert import quaternion_from_yaw, world_from_body

    plant = scenario.make_plant()
    dt = float(plant.control_dt)
    duration = float(config.duration_s if config.duration_s is not None else scenario.duration_s)
    n_steps = int(round(duration / dt))
    topics = config.topics

    init_node(config.node_name, sim_time=config.sim_time, timeout_s=master_timeout_s)
    lock = threading.Lock()
    sim_t = [0.0]
    cmd = {"left": [0.0, -math.inf], "right": [0.0, -math.inf]}  # value, simulated receive time

    def on_cmd(side: str):
        def callback(msg) -> None:
            with lock:
                cmd[side][0] = float(msg.data)
                cmd[side][1] = sim_t[0]
        return callback

    odom_pub = sync_publisher(topics.odom, data_class=Odometry)  # the state leaves in this thread, at once
    gps_pubs = None
    if config.publish_gps_imu:
        from geometry_msgs.msg import Vector3Stamped
        from sensor_msgs.msg import Imu, NavSatFix, NavSatStatus

        from c3d_asv.ros.gpsimu import Datum, geodetic_from_local

        datum = Datum(*config.gps_datum)
        gps_pubs = (sync_publisher(topics.gps_fix, data_class=NavSatFix),
                    sync_publisher(topics.gps_vel, data_class=Vector3Stamped),
                    sync_publisher(topics.imu, data_class=Imu))

        def publish_gps_imu(t: float, eta, nu) -> None:
            fix_pub, vel_pub, imu_pub = gps_pubs
            st = stamp(t)
            vx, vy = world_from_body(float(nu[0]), float(nu[1]), float(eta[2]))
            vel = Vector3Stamped()
            vel.header.stamp, vel.header.frame_id = st, config.frame_id
            vel.vector.x, vel.vector.y = vx, vy
            imu = Imu()
            imu.header.stamp, imu.header.frame_id = st, config.child_frame_id
            q = quaternion_from_yaw(float(eta[2]))
            imu.orientation.x, imu.orientation.y, imu.orientation.z, imu.orientation.w = q
            imu.angular_velocity.z = float(nu[2])
            fix = NavSatFix()
            fix.header.stamp, fix.header.frame_id = st, config.child_frame_id
            fix.status.status, fix.status.service = NavSatStatus.STATUS_FIX, NavSatStatus.SERVICE_GPS
            fix.latitude, fix.longitude = geodetic_from_local(east=float(eta[0]), north=float(eta[1]), datum=datum)
            fix.position_covariance_type = NavSatFix.COVARIANCE_TYPE_UNKNOWN
            vel_pub.publish(vel)
            imu_pub.publish(imu)
            fix_pub.publish(fix)
    truth_pub = rospy.Publisher(topics.truth, Odometry, queue_size=10)
    # /clock synchronous too: it leaves before the state stamped with it (a queued /clock could
    # arrive after the state, which the backseat would then see stamped ahead of its clock)
    clock_pub = sync_publisher("/clock", data_class=Clock) if config.sim_time else None
    goal_pub = rospy.Publisher(topics.goal, PoseStamped, queue_size=1, latch=True) if config.publish_goal else None
    left_sub = rospy.Subscriber(topics.left_cmd, Float32, on_cmd("left"), queue_size=10, tcp_nodelay=True)
    right_sub = rospy.Subscriber(topics.right_cmd, Float32, on_cmd("right"), queue_size=10, tcp_nodelay=True)

    # ROS time of simulated t = 0: fixed under simulated time; in wall mode, set when the run
    # starts (after waiting for the backseat), so that stamps follow the wall clock
    epoch = [int(round((config.epoch_s if config.epoch_s is not None else float(int(time.time()))) * 1e9))
             if config.sim_time else time.time_ns()]

    def stamp(t: float):
        secs, nsecs = ros_time_ns(epoch_ns=epoch[0], t=t)
        return rospy.Time(secs, nsecs)

    def odometry(t: float, eta, nu) -> Odometry:
        m = Odometry()
        m.header.stamp = stamp(t)
        m.header.frame_id = config.frame_id
        m.child_frame_id = config.child_frame_id
        p = m.pose.pose
        p.position.x, p.position.y, p.position.z = float(eta[0]), float(eta[1]), 0.0
        qx, qy, qz, qw = quaternion_from_yaw(float(eta[2]))
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = qx, qy, qz, qw
        if config.twist_frame == "world":
            vx, vy = world_from_body(float(nu[0]), float(nu[1]), float(eta[2]))
        else:
            vx, vy = float(nu[0]), float(nu[1])
        m.twist.twist.linear.x, m.twist.twist.linear.y = vx, vy
        m.twist.twist.angular.z = float(nu[2])
        return m

    def publish_goal() -> None:
        g = PoseStamped()
        g.header.stamp = stamp(0.0)
        g.header.frame_id = config.frame_id
        g.pose.position.x, g.pose.position.y = float(scenario.goal[0]), float(scenario.goal[1])
        qx, qy, qz, qw = quaternion_from_yaw(float(scenario.goal[2]))
        g.pose.orientation.x, g.pose.orientation.y, g.pose.orientation.z, g.pose.orientation.w = qx, qy, qz, qw
        goal_pub.publish(g)

    log = {k: [] for k in ("t", "stamp_ns", "true_eta", "true_nu", "meas_eta", "meas_nu", "commands",
                           "command_age_s", "published")}
    last_sample = [None]

    def publish_all(obs) -> None:
        t = float(obs.t)
        truth = plant.truth
        if clock_pub is not None:
            clock_pub.publish(Clock(clock=stamp(t)))
        sample = (float(obs.pose_stamp), float(obs.velocity_stamp))
        fresh = sample != last_sample[0] and math.isfinite(max(sample))
        if fresh:
            odom_pub.publish(odometry(max(sample), obs.eta, obs.nu))
            if gps_pubs is not None:
                publish_gps_imu(max(sample), obs.eta, obs.nu)
            last_sample[0] = sample
        truth_pub.publish(odometry(t, truth.eta, truth.nu))
        log["t"].append(t)
        log["stamp_ns"].append(epoch[0] + int(round(t * 1e9)))
        log["true_eta"].append(np.asarray(truth.eta, dtype=float))
        log["true_nu"].append(np.asarray(truth.nu, dtype=float))
        log["meas_eta"].append(np.asarray(obs.eta, dtype=float))
        log["meas_nu"].append(np.asarray(obs.nu, dtype=float))
        log["published"].append(bool(fresh))

    plant.reset(seed=seed, initial_pose=scenario.initial_pose)
    plant.step(np.zeros(2))  # warm up (compiled code loads on the first step), then start afresh
    obs = plant.reset(seed=seed, initial_pose=scenario.initial_pose)
    if goal_pub is not None:
        publish_goal()
    if config.wait_for_backseat_s > 0:
        deadline = time.monotonic() + config.wait_for_backseat_s
        while not rospy.is_shutdown() and time.monotonic() < deadline:
            state_subs = odom_pub.get_num_connections()
            if gps_pubs is not None:  # a gps_imu backseat counts once, when connected to all three
                state_subs += min(p.get_num_connections() for p in gps_pubs)
            # under simulated time every subscriber also needs /clock before the first state: a
            # node that gets states without it reads time 0 and sees them stamped in the future
            clock_subs = clock_pub.get_num_connections() if clock_pub is not None else state_subs
            if min(state_subs, clock_subs) >= config.min_state_subscribers and left_sub.get_num_connections() >= 1 \
                    and right_sub.get_num_connections() >= 1:
                break
            time.sleep(0.02)
        else:
            if not rospy.is_shutdown():
                rospy.logwarn("c3d frontseat: no backseat connected; starting anyway")

    period = dt / config.speed  # wall s per step
    late = 0
    if not config.sim_time:
        epoch[0] = time.time_ns()
    wall0 = time.monotonic()
    publish_all(obs)
    completed = True
    for k in range(n_steps):
        target = wall0 + (k + 1) * period
        while True:
            if rospy.is_shutdown():
                break
            remaining = target - time.monotonic()
            if remaining <= 0:
                break
            time.sleep(min(remaining, 0.05))
        if rospy.is_shutdown():
            completed = False
            break
        lag = time.monotonic() - target
        if lag > period:  # overrun: keep the step spacing, do not burst
            late += 1
            wall0 += lag
            if not config.sim_time:  # on the wall clock, stamps must keep telling the wall time
                epoch[0] += int(lag * 1e9)
        with lock:
            t_now = sim_t[0]
            a = np.zeros(2)
            ages = np.zeros(2)
            for i, side in enumerate(("left", "right")):
                value, t_rx = cmd[side]
                ages[i] = t_now - t_rx
                a[i] = value if (ages[i] <= config.cmd_timeout_s + 1e-9 and math.isfinite(value)) else 0.0
        log["commands"].append(a.copy())
        log["command_age_s"].append(ages)
        obs = plant.step(a)
        with lock:
            sim_t[0] = float(obs.t)
        publish_all(obs)
    if completed:
        time.sleep(0.3)  # let the last messages leave the publishers' queues before the node exits
    log["commands"].append(np.zeros(2))
    log["command_age_s"].append(np.full(2, np.nan))
    if log_path is not None:
        _write_log(Path(log_path), log, late)
    return 0 if completed else 130


def _write_log(path: Path, log: dict, late: int) -> None:
    from c3d_asv.io import atomic_write

    arrays = {k: np.asarray(v) for k, v in log.items()}
    arrays["stamp_ns"] = np.asarray(log["stamp_ns"], dtype=np.int64)
    n = len(arrays["t"])
    arrays["commands"] = arrays["commands"][:n]
    arrays["command_age_s"] = arrays["command_age_s"][:n]
    arrays["late_steps"] = np.array(late)
    atomic_write(path, lambda fh: np.savez(fh, **arrays))
