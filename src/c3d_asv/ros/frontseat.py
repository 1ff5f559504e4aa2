"""The frontseat: the project's simulator behind VRX's ROS 1 topics.

One node simulates one vessel (:func:`run_frontseat`) or every vessel of a fleet file
(:func:`run_fleet_frontseat`: each on its topics under its name, all stepped together, in
the same gusts, under one ``/clock``).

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

from c3d_asv.errors import C3DInputError
from c3d_asv.ros.config import FrontseatConfig

__all__ = ["run_frontseat", "run_fleet_frontseat", "ros_time_ns"]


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
    boat = _Boat(scenario=scenario, plant=scenario.make_plant(), topics=config.topics, seed=seed,
                 log_path=None if log_path is None else Path(log_path))
    return _run([boat], config, duration_s=scenario.duration_s, master_timeout_s=master_timeout_s)


def run_fleet_frontseat(fleet, config: FrontseatConfig, *, seed: int | None = None,
                        log_dir: str | Path | None = None, master_timeout_s: float = 10.0) -> int:
    """Run every vessel of a fleet file in one node, on one clock, until the duration ends.

    The vessels share the water as in ``c3d fleet``: vessel ``i`` seeds its plant with
    ``seed + i`` and, with the file's ``shared_weather``, all feel the same gusts. Each one's
    topics are ``config.topics`` under its name (``/alpha/wamv/sensors/position/p3d_wamv``, ...;
    :meth:`Topics.namespaced`), and under ``sim_time`` one ``/clock`` paces them all. No goal
    is published: the fleet coordinator (``c3d ros fleet``) hands them out, and a backseat
    started with ``--scenario FILE --vessel NAME`` already has its own.

    Parameters
    ----------
    fleet : FleetScenario
        From :func:`c3d_asv.fleet.load_fleet`.
    config : FrontseatConfig
        As for :func:`run_frontseat`; ``topics`` are the names each vessel's are made from,
        ``publish_goal`` is ignored, ``min_state_subscribers`` counts per vessel.
    seed : int, optional
        Default: the file's seed.
    log_dir : path, optional
        Where to write each vessel's run log (``NAME.npz``, as :func:`run_frontseat` writes).
    master_timeout_s : float
        How long to wait for the ROS master, s.

    Returns
    -------
    int
        0 when the duration was completed, 130 when interrupted first.
    """
    base = fleet.seed if seed is None else int(seed)
    boats = [_Boat(scenario=scn, plant=plant, topics=config.topics.namespaced(name), seed=base + i,
                   log_path=None if log_dir is None else Path(log_dir) / f"{name}.npz", publish_goal=False)
             for i, (name, scn, plant) in enumerate(zip(fleet.vessel_names, fleet.vessels,
                                                        fleet.make_plants(seed=base)))]
    return _run(boats, config, duration_s=fleet.duration_s, master_timeout_s=master_timeout_s)


class _Boat:
    """One simulated vessel of a frontseat: its plant, topics, latest commands and run log."""

    def __init__(self, *, scenario, plant, topics, seed: int, log_path: Path | None,
                 publish_goal: bool = True) -> None:
        self.scenario = scenario
        self.plant = plant
        self.topics = topics
        self.seed = int(seed)
        self.log_path = log_path
        self.publish_goal = publish_goal
        self.cmd = {"left": [0.0, -math.inf], "right": [0.0, -math.inf]}  # value, simulated receive time
        self.log = {k: [] for k in ("t", "stamp_ns", "true_eta", "true_nu", "meas_eta", "meas_nu", "commands",
                                    "command_age_s", "published")}
        self.last_sample = None
        self.obs = None
        # its ROS ends, made once the node is up (_run)
        self.odom_pub = self.truth_pub = self.goal_pub = self.gps_pubs = None
        self.subs: tuple = ()

    def reset(self):
        """Start the plant afresh (after a warm-up step: compiled code loads on the first one)."""
        self.plant.reset(seed=self.seed, initial_pose=self.scenario.initial_pose)
        self.plant.step(np.zeros(2))
        self.obs = self.plant.reset(seed=self.seed, initial_pose=self.scenario.initial_pose)

    def command(self, *, t_now: float, timeout_s: float) -> np.ndarray:
        """The commands to apply from ``t_now`` (a command older than ``timeout_s`` is 0); logged."""
        a = np.zeros(2)
        ages = np.zeros(2)
        for i, side in enumerate(("left", "right")):
            value, t_rx = self.cmd[side]
            ages[i] = t_now - t_rx
            a[i] = value if (ages[i] <= timeout_s + 1e-9 and math.isfinite(value)) else 0.0
        self.log["commands"].append(a.copy())
        self.log["command_age_s"].append(ages)
        return a

    def write_log(self, late: int) -> None:
        if self.log_path is None:
            return
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.log["commands"].append(np.zeros(2))
        self.log["command_age_s"].append(np.full(2, np.nan))
        _write_log(self.log_path, self.log, late)


def _run(boats: list[_Boat], config: FrontseatConfig, *, duration_s: float, master_timeout_s: float) -> int:
    """The frontseat node over one or more boats sharing the clock (see the module notes)."""
    from c3d_asv.ros.runtime import init_node, require_ros, sync_publisher

    rospy = require_ros()
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float32

    from c3d_asv.ros.convert import quaternion_from_yaw, world_from_body

    dt = float(boats[0].plant.control_dt)
    if any(abs(float(b.plant.control_dt) - dt) > 1e-12 for b in boats):
        raise C3DInputError("simulation.control_dt_s: every vessel of a frontseat must have the same control period")
    duration = float(config.duration_s if config.duration_s is not None else duration_s)
    n_steps = int(round(duration / dt))

    init_node(config.node_name, sim_time=config.sim_time, timeout_s=master_timeout_s)
    lock = threading.Lock()
    sim_t = [0.0]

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

    if config.publish_gps_imu:
        from geometry_msgs.msg import Vector3Stamped
        from sensor_msgs.msg import Imu, NavSatFix, NavSatStatus

        from c3d_asv.ros.gpsimu import Datum, geodetic_from_local

        datum = Datum(*config.gps_datum)

    def publish_gps_imu(pubs, t: float, eta, nu) -> None:
        fix_pub, vel_pub, imu_pub = pubs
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

    def on_cmd(boat: _Boat, side: str):
        def callback(msg) -> None:
            with lock:
                boat.cmd[side][0] = float(msg.data)
                boat.cmd[side][1] = sim_t[0]
        return callback

    # per boat: the state leaves in this thread, at once (synchronous publishers)
    for boat in boats:
        topics = boat.topics
        boat.odom_pub = sync_publisher(topics.odom, data_class=Odometry)
        boat.gps_pubs = None
        if config.publish_gps_imu:
            boat.gps_pubs = (sync_publisher(topics.gps_fix, data_class=NavSatFix),
                             sync_publisher(topics.gps_vel, data_class=Vector3Stamped),
                             sync_publisher(topics.imu, data_class=Imu))
        boat.truth_pub = rospy.Publisher(topics.truth, Odometry, queue_size=10)
        boat.goal_pub = (rospy.Publisher(topics.goal, PoseStamped, queue_size=1, latch=True)
                         if config.publish_goal and boat.publish_goal else None)
        boat.subs = (rospy.Subscriber(topics.left_cmd, Float32, on_cmd(boat, "left"), queue_size=10, tcp_nodelay=True),
                     rospy.Subscriber(topics.right_cmd, Float32, on_cmd(boat, "right"), queue_size=10,
                                      tcp_nodelay=True))
    # /clock synchronous too: it leaves before the state stamped with it (a queued /clock could
    # arrive after the state, which the backseat would then see stamped ahead of its clock)
    clock_pub = sync_publisher("/clock", data_class=Clock) if config.sim_time else None

    def publish_goal(boat: _Boat) -> None:
        goal = boat.scenario.goal
        g = PoseStamped()
        g.header.stamp = stamp(0.0)
        g.header.frame_id = config.frame_id
        g.pose.position.x, g.pose.position.y = float(goal[0]), float(goal[1])
        qx, qy, qz, qw = quaternion_from_yaw(float(goal[2]))
        g.pose.orientation.x, g.pose.orientation.y, g.pose.orientation.z, g.pose.orientation.w = qx, qy, qz, qw
        boat.goal_pub.publish(g)

    def publish_boat(boat: _Boat, t: float) -> None:
        obs, truth, log = boat.obs, boat.plant.truth, boat.log
        sample = (float(obs.pose_stamp), float(obs.velocity_stamp))
        fresh = sample != boat.last_sample and math.isfinite(max(sample))
        if fresh:
            boat.odom_pub.publish(odometry(max(sample), obs.eta, obs.nu))
            if boat.gps_pubs is not None:
                publish_gps_imu(boat.gps_pubs, max(sample), obs.eta, obs.nu)
            boat.last_sample = sample
        boat.truth_pub.publish(odometry(t, truth.eta, truth.nu))
        log["t"].append(t)
        log["stamp_ns"].append(epoch[0] + int(round(t * 1e9)))
        log["true_eta"].append(np.asarray(truth.eta, dtype=float))
        log["true_nu"].append(np.asarray(truth.nu, dtype=float))
        log["meas_eta"].append(np.asarray(obs.eta, dtype=float))
        log["meas_nu"].append(np.asarray(obs.nu, dtype=float))
        log["published"].append(bool(fresh))

    def publish_all(t: float) -> None:
        if clock_pub is not None:
            clock_pub.publish(Clock(clock=stamp(t)))
        for boat in boats:
            publish_boat(boat, t)

    def connected(boat: _Boat) -> bool:
        state_subs = boat.odom_pub.get_num_connections()
        if boat.gps_pubs is not None:  # a gps_imu backseat counts once, when connected to all three
            state_subs += min(p.get_num_connections() for p in boat.gps_pubs)
        # under simulated time every subscriber also needs /clock before the first state: a
        # node that gets states without it reads time 0 and sees them stamped in the future
        clock_subs = clock_pub.get_num_connections() if clock_pub is not None else state_subs
        return min(state_subs, clock_subs) >= config.min_state_subscribers \
            and all(s.get_num_connections() >= 1 for s in boat.subs)

    for boat in boats:
        boat.reset()
        if boat.goal_pub is not None:
            publish_goal(boat)
    if config.wait_for_backseat_s > 0:
        deadline = time.monotonic() + config.wait_for_backseat_s
        while not rospy.is_shutdown() and time.monotonic() < deadline:
            if all(connected(b) for b in boats):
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
    publish_all(float(boats[0].obs.t))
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
            commands = [b.command(t_now=t_now, timeout_s=config.cmd_timeout_s) for b in boats]
        for boat, a in zip(boats, commands):
            boat.obs = boat.plant.step(a)
        with lock:
            sim_t[0] = float(boats[0].obs.t)
        publish_all(sim_t[0])
    if completed:
        time.sleep(0.3)  # let the last messages leave the publishers' queues before the node exits
    for boat in boats:
        boat.write_log(late)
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
