"""Settings of the ROS nodes: topic names, rates, frames (frozen, validated, no ROS needed).

Default topics follow VRX (ROS 1, 1.3 onward):

======================================  ============================  =========================
topic                                   type                          role
======================================  ============================  =========================
``/wamv/sensors/position/p3d_wamv``     nav_msgs/Odometry             vessel state (in)
``/wamv/thrusters/left_thrust_cmd``     std_msgs/Float32, [-1, 1]     port thruster (out)
``/wamv/thrusters/right_thrust_cmd``    std_msgs/Float32, [-1, 1]     starboard thruster (out)
``/c3d/goal``                           geometry_msgs/PoseStamped     station-keeping goal (in)
``/c3d/retrain``                        std_msgs/Empty                manual retrain (in)
``/c3d/model``                          std_msgs/String (a path)      model to install (in)
``/c3d/status``                         std_msgs/String (JSON)        backseat status (out)
``/c3d/truth``                          nav_msgs/Odometry             simulator truth (frontseat)
``/clock``                              rosgraph_msgs/Clock           simulated time (frontseat)
``/wamv/sensors/gps/gps/fix``           sensor_msgs/NavSatFix         GPS fix (``gps_imu`` in)
``/wamv/sensors/gps/gps/fix_velocity``  geometry_msgs/Vector3Stamped  GPS velocity, ENU (``gps_imu``)
``/wamv/sensors/imu/imu/data``          sensor_msgs/Imu               IMU (``gps_imu`` in)
======================================  ============================  =========================

The goal is a ``geometry_msgs/PoseStamped`` in the local ENU frame (position x east, y north,
m; heading from the orientation quaternion), not VRX's ``geographic_msgs/GeoPoseStamped``
(latitude/longitude), which Debian does not package; a small relay that projects VRX's goal
onto the local frame can publish it.

A fleet's vessel has the same topics under its name (``/alpha/wamv/thrusters/left_thrust_cmd``,
``/alpha/c3d/goal``, ...; :meth:`Topics.namespaced`): the frontseat of a fleet file publishes
them, and a backseat or frontseat given ``--vessel NAME`` takes them by default.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from c3d_asv.errors import C3DInputError
from c3d_asv.ros.convert import check_twist_frame
from c3d_asv.ros.gate import GateSettings
from c3d_asv.ros.gpsimu import STATE_SOURCES, Datum

__all__ = ["Topics", "BackseatConfig", "FrontseatConfig", "MODES"]

MODES = ("timer", "event")


def _positive(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise C3DInputError(f"{name}: must be a number > 0, got {value!r}")


_TOPIC_FIELDS = ("odom", "left_cmd", "right_cmd", "goal", "retrain", "model", "status", "truth", "gps_fix", "gps_vel",
                 "imu")


@dataclass(frozen=True)
class Topics:
    """Topic names (see the module table)."""

    odom: str = "/wamv/sensors/position/p3d_wamv"
    left_cmd: str = "/wamv/thrusters/left_thrust_cmd"
    right_cmd: str = "/wamv/thrusters/right_thrust_cmd"
    goal: str = "/c3d/goal"
    retrain: str = "/c3d/retrain"
    model: str = "/c3d/model"
    status: str = "/c3d/status"
    truth: str = "/c3d/truth"
    gps_fix: str = "/wamv/sensors/gps/gps/fix"
    gps_vel: str = "/wamv/sensors/gps/gps/fix_velocity"
    imu: str = "/wamv/sensors/imu/imu/data"

    def __post_init__(self) -> None:
        for name in _TOPIC_FIELDS:
            value = getattr(self, name)
            if not isinstance(value, str) or not value or " " in value:
                raise C3DInputError(f"topic {name}: must be a non-empty name without spaces, got {value!r}")

    def namespaced(self, name: str) -> "Topics":
        """These topics under ``/{name}``: a fleet's vessel (``/alpha/wamv/sensors/position/p3d_wamv``).

        Examples
        --------
        >>> Topics().namespaced("alpha").left_cmd
        '/alpha/wamv/thrusters/left_thrust_cmd'
        """
        if not isinstance(name, str) or re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name) is None:
            raise C3DInputError(f"vessel name: a ROS namespace must be letters, digits and underscores, starting "
                                f"with a letter; got {name!r}")
        return Topics(**{f: f"/{name}/{getattr(self, f).lstrip('/')}" for f in _TOPIC_FIELDS})


@dataclass(frozen=True)
class BackseatConfig:
    """Settings of the backseat (controller) node.

    Parameters
    ----------
    topics : Topics
        Topic names.
    control_rate_hz : float
        Rate of the control timer, Hz (default 10, i.e. the paper's 0.1 s period).
    mode : {"timer", "event"}
        ``"timer"`` (default): a command is computed and published on each tick of the
        control timer from the latest valid state. ``"event"``: on each valid state message
        (the lowest latency; what ``c3d bench ros`` measures); thrust is then published at
        the rate of the state stream.
    gate : GateSettings
        Fail-safe: no valid state for ``gate.timeout_s`` (default 0.5 s) -> zero thrust.
    watchdog_hz : float
        Rate at which the fail-safe is checked, Hz (default 20).
    status_rate_hz : float
        Rate of the status topic, Hz (default 2); it is also published on every fail-safe,
        resume, goal and retrain event.
    twist_frame : {"world", "body"}
        Frame of the Odometry's linear twist (VRX's p3d: world; see :mod:`c3d_asv.ros.convert`).
    goal : tuple of float or None
        Initial goal ``(x m, y m, psi rad)``; without one the node waits for the goal topic
        (zero thrust, reason ``no_goal``).
    sim_time : bool
        Use ROS simulated time (``/use_sim_time``; the frontseat publishes ``/clock``).
    node_name : str
        ROS node name.
    state_source : {"odometry", "gps_imu"}
        ``"odometry"`` (default): nav_msgs/Odometry on ``topics.odom``. ``"gps_imu"``: a GPS
        fix, a GPS velocity and an IMU on ``topics.gps_fix``, ``gps_vel``, ``imu``
        (:mod:`c3d_asv.ros.gpsimu`).
    datum : tuple of float or None
        ``gps_imu``: ``(lat deg, lon deg)`` of the local frame's origin (the goal is in this
        frame); ``None``: the first fix.
    """

    topics: Topics = field(default_factory=Topics)
    control_rate_hz: float = 10.0
    mode: str = "timer"
    gate: GateSettings = field(default_factory=GateSettings)
    watchdog_hz: float = 20.0
    status_rate_hz: float = 2.0
    twist_frame: str = "world"
    goal: tuple[float, float, float] | None = None
    sim_time: bool = False
    node_name: str = "c3d_backseat"
    state_source: str = "odometry"
    datum: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        _positive("control_rate_hz", self.control_rate_hz)
        if self.state_source not in STATE_SOURCES:
            raise C3DInputError(f"state_source: must be one of {', '.join(STATE_SOURCES)}, got {self.state_source!r}")
        if self.datum is not None:
            d = tuple(self.datum)
            if len(d) != 2:
                raise C3DInputError(f"datum: must be (lat deg, lon deg), got {self.datum!r}")
            Datum(*d)  # validates
            object.__setattr__(self, "datum", tuple(float(v) for v in d))
        _positive("watchdog_hz", self.watchdog_hz)
        _positive("status_rate_hz", self.status_rate_hz)
        if self.mode not in MODES:
            raise C3DInputError(f"mode: must be one of {', '.join(MODES)}, got {self.mode!r}")
        check_twist_frame(self.twist_frame)
        if self.goal is not None:
            g = tuple(self.goal)
            if len(g) != 3 or not all(isinstance(v, (int, float)) and math.isfinite(v) for v in g):
                raise C3DInputError(f"goal: must be three finite numbers (x m, y m, psi rad), got {self.goal!r}")
            object.__setattr__(self, "goal", tuple(float(v) for v in g))

    @property
    def control_dt(self) -> float:
        """Control period, s."""
        return 1.0 / self.control_rate_hz


@dataclass(frozen=True)
class FrontseatConfig:
    """Settings of the frontseat (simulator) node.

    Parameters
    ----------
    topics : Topics
        Topic names.
    speed : float
        Real-time factor: simulated seconds per wall second (default 1). Any value other than
        1 needs ``sim_time`` (stamps and ``/clock`` then run at the accelerated rate).
    sim_time : bool
        Publish ``/clock`` and stamp messages with simulated time (and set ``/use_sim_time``).
    cmd_timeout_s : float
        A thrust command older than this is taken as 0, simulated s (VRX: 1.0).
    twist_frame : {"world", "body"}
        Frame in which the Odometry's linear twist is published (VRX's p3d: world).
    frame_id, child_frame_id : str
        Frames written into the Odometry headers.
    publish_goal : bool
        Publish the scenario's goal (latched) on the goal topic.
    duration_s : float or None
        Simulated time to run, s (default: the scenario's duration).
    wait_for_backseat_s : float
        Before the first step, wait up to this long (wall s) for ``min_state_subscribers``
        connections on the state topic (and as many on ``/clock`` under ``sim_time``) and a
        publisher on each thrust topic; 0 does not wait.
    min_state_subscribers : int
        Connections to wait for on the state topic (2 with a backseat and a recorder); with
        ``publish_gps_imu``, plus the fewest connections of the three GPS / IMU topics.
    epoch_s : float or None
        ROS time of simulated time 0 under ``sim_time``, s (default: the wall clock at start,
        whole seconds).
    node_name : str
        ROS node name.
    publish_gps_imu : bool
        Also publish the measured state as a GPS fix, a GPS velocity (ENU) and an IMU message
        (same stamp as the Odometry) on ``topics.gps_fix``, ``gps_vel``, ``imu``.
    gps_datum : tuple of float
        ``(lat deg, lon deg)`` of the simulator's origin for the GPS fix.
    """

    topics: Topics = field(default_factory=Topics)
    speed: float = 1.0
    sim_time: bool = False
    cmd_timeout_s: float = 1.0
    twist_frame: str = "world"
    frame_id: str = "map"
    child_frame_id: str = "wamv/base_link"
    publish_goal: bool = True
    duration_s: float | None = None
    wait_for_backseat_s: float = 0.0
    min_state_subscribers: int = 1
    epoch_s: float | None = None
    node_name: str = "c3d_frontseat"
    publish_gps_imu: bool = False
    gps_datum: tuple[float, float] = (-33.7227, 150.6740)

    def __post_init__(self) -> None:
        _positive("speed", self.speed)
        d = tuple(self.gps_datum)
        if len(d) != 2:
            raise C3DInputError(f"gps_datum: must be (lat deg, lon deg), got {self.gps_datum!r}")
        Datum(*d)
        object.__setattr__(self, "gps_datum", tuple(float(v) for v in d))
        _positive("cmd_timeout_s", self.cmd_timeout_s)
        check_twist_frame(self.twist_frame)
        if self.speed != 1.0 and not self.sim_time:
            raise C3DInputError("speed: a real-time factor other than 1 needs simulated time (--sim-time)")
        if self.duration_s is not None:
            _positive("duration_s", self.duration_s)
        if isinstance(self.wait_for_backseat_s, bool) or not isinstance(self.wait_for_backseat_s, (int, float)) \
                or not math.isfinite(self.wait_for_backseat_s) or self.wait_for_backseat_s < 0:
            raise C3DInputError(f"wait_for_backseat_s: must be a number >= 0, got {self.wait_for_backseat_s!r}")
        if isinstance(self.min_state_subscribers, bool) or not isinstance(self.min_state_subscribers, int) \
                or self.min_state_subscribers < 0:
            raise C3DInputError(f"min_state_subscribers: must be an integer >= 0, got {self.min_state_subscribers!r}")
        if self.epoch_s is not None:
            _positive("epoch_s", self.epoch_s)
