"""``c3d ros fleet FILE``: the fleet's give-way rule as a ROS 1 node, for boats on the water.

Each vessel of the fleet file runs its own backseat (``c3d ros backseat --scenario FILE
--vessel NAME`` with its own topics). The coordinator subscribes every vessel's odometry and
backseat status, applies :class:`~c3d_asv.fleet.separation.SeparationRule` at ``rate_hz`` and
publishes each vessel's goal (``geometry_msgs/PoseStamped``, latched) at start and whenever its
order changes; the backseat takes a new goal with ``set_goal``, so C3D keeps what it learnt. A
vessel whose state is older than ``timeout_s`` is taken as a lost fix (it keeps its order and
the others do not count on it); one whose status says ``"supervisor_state": "EXCITING"`` (C3D's
random-walk excitation) is restricted in its ability to manoeuvre. The orders go out as JSON on ``status`` too.

Topic names are formats with ``{name}``, the vessel's name (defaults in :class:`FleetTopics`).
"""

from __future__ import annotations

import json
import math
import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from c3d_asv.control.base import EXCITING
from c3d_asv.errors import C3DInputError
from c3d_asv.ros.convert import world_from_body

if TYPE_CHECKING:  # the fleet package is imported when a coordinator is made, not to list the options
    from c3d_asv.fleet.scenario import FleetScenario
    from c3d_asv.fleet.separation import Order

__all__ = ["FleetTopics", "FleetCoordinatorCore", "run_fleet_coordinator"]


@dataclass(frozen=True)
class FleetTopics:
    """Per-vessel topic formats (``{name}``: the vessel's name) and the coordinator's status topic."""

    odom: str = "/{name}/wamv/sensors/position/p3d_wamv"
    goal: str = "/{name}/c3d/goal"
    status: str = "/{name}/c3d/status"
    fleet_status: str = "/c3d/fleet/status"

    def __post_init__(self) -> None:
        for field in ("odom", "goal", "status"):
            value = getattr(self, field)
            if "{name}" not in value:
                raise C3DInputError(f"--{field}-topic: must contain {{name}} (each vessel has its own), got {value!r}")
            try:
                value.format(name="x")
            except (KeyError, IndexError, ValueError):
                raise C3DInputError(f"--{field}-topic: only {{name}} may appear in braces, got {value!r}") from None

    def of(self, field: str, name: str) -> str:
        """The topic ``field`` of vessel ``name``."""
        return getattr(self, field).format(name=name)


class FleetCoordinatorCore:
    """The coordinator's logic without ROS (thread-safe): latest states in, changed goals out.

    Parameters
    ----------
    fleet : FleetScenario
    timeout_s : float
        A state older than this is a lost fix, s (> 0).

    Examples
    --------
    >>> from c3d_asv.fleet import fleet_from_dict
    >>> fleet = fleet_from_dict({"name": "f", "duration_s": 60.0, "vessels": [
    ...     {"name": "a", "goal": {"x_m": 30.0, "y_m": 0.0}},
    ...     {"name": "b", "goal": {"x_m": 0.0, "y_m": 30.0, "heading_deg": 90.0}}]})
    >>> core = FleetCoordinatorCore(fleet=fleet, timeout_s=1.0)
    >>> [name for name, _ in core.tick(now=0.0)]      # every vessel's goal, at start
    ['a', 'b']
    >>> core.on_state("a", eta=(-10.0, 0.0, 0.0), nu=(1.0, 0.0, 0.0), now=0.1)
    >>> core.on_state("b", eta=(0.0, -3.0, math.pi / 2), nu=(1.0, 0.0, 0.0), now=0.1)
    >>> [(name, order.kind) for name, order in core.tick(now=0.2)]
    [('b', 'wait')]
    """

    def __init__(self, *, fleet: FleetScenario, timeout_s: float = 1.0) -> None:
        if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s) and timeout_s > 0):
            raise C3DInputError(f"--timeout: must be a number > 0, got {timeout_s!r}")
        self.fleet = fleet
        self.names = fleet.vessel_names
        self.timeout_s = float(timeout_s)
        self.rule = fleet.rule()
        n = len(self.names)
        self._pos = np.full((n, 2), np.nan)
        self._vel = np.zeros((n, 2))
        self._seen = np.full(n, -math.inf)
        self._restricted = [False] * n
        self._sent: list[Order | None] = [None] * n
        self._lock = threading.Lock()

    def _index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise C3DInputError(f"vessel: {name!r} is not in the fleet ({', '.join(self.names)})") from None

    def on_state(self, name: str, *, eta, nu, now: float) -> None:
        """A vessel's pose ``(x m, y m, psi rad)`` and body velocity ``(u m/s, v m/s, r rad/s)``;
        a state that is not finite is ignored (the last one ages out)."""
        i = self._index(name)
        x, y, psi = (float(v) for v in eta[:3])
        u, v = float(nu[0]), float(nu[1])
        if not all(math.isfinite(a) for a in (x, y, psi, u, v)):
            return
        with self._lock:
            self._pos[i] = (x, y)
            self._vel[i] = world_from_body(u, v, psi)
            self._seen[i] = float(now)

    def on_status(self, name: str, status: dict) -> None:
        """A vessel's backseat status: its ``supervisor_state`` (a controller's ``state``)."""
        i = self._index(name)
        state = status.get("supervisor_state", status.get("state")) if isinstance(status, dict) else None
        with self._lock:
            self._restricted[i] = state == EXCITING

    def tick(self, *, now: float) -> list[tuple[str, Order]]:
        """Apply the rule; the vessels whose goal changed since the last tick (all at the first)."""
        with self._lock:
            fresh = (float(now) - self._seen) <= self.timeout_s
            pos = np.where(fresh[:, None], self._pos, np.nan)
            orders = self.rule.update(t=float(now), positions=pos, velocities=self._vel,
                                      restricted=list(self._restricted))
            changed: list[tuple[str, Order]] = []
            for i, order in enumerate(orders):
                if self._sent[i] is None or order.goal != self._sent[i].goal:
                    self._sent[i] = order
                    changed.append((self.names[i], order))
            return changed

    def status(self, *, now: float) -> dict:
        """JSON-ready: every vessel's order, whether its state is fresh and whether it is restricted."""
        with self._lock:
            return {"t": float(now), "vessels": {
                name: {"kind": o.kind if o else None, "other": None if o is None or o.other is None else self.names[o.other],
                       "goal": list(o.goal) if o else None,
                       "fresh": bool(float(now) - self._seen[i] <= self.timeout_s),
                       "restricted": self._restricted[i]}
                for i, (name, o) in enumerate(zip(self.names, self._sent))}}


def run_fleet_coordinator(fleet: FleetScenario, *, topics: FleetTopics = FleetTopics(), rate_hz: float = 10.0,
                          timeout_s: float = 1.0, twist_frame: str = "world", sim_time: bool = False,
                          node_name: str = "c3d_fleet", master_timeout_s: float = 10.0) -> int:
    """Run the coordinator node until ROS shuts down (SIGINT); returns the exit code.

    Raises
    ------
    RosUnavailableError
        ROS 1 is not installed (one-line hint).
    C3DInputError
        No master answered within ``master_timeout_s``; a bad rate or timeout.
    """
    from c3d_asv.ros.convert import check_twist_frame, quaternion_from_yaw, state_from_odometry
    from c3d_asv.ros.runtime import init_node, require_ros

    rospy = require_ros()
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from std_msgs.msg import String

    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise C3DInputError(f"--rate: must be a number > 0, got {rate_hz!r}")
    check_twist_frame(twist_frame)
    core = FleetCoordinatorCore(fleet=fleet, timeout_s=timeout_s)
    init_node(node_name, sim_time=sim_time, timeout_s=master_timeout_s)
    goal_pubs = {name: rospy.Publisher(topics.of("goal", name), PoseStamped, queue_size=10, latch=True)
                 for name in core.names}
    status_pub = rospy.Publisher(topics.fleet_status, String, queue_size=10, latch=True)

    def now() -> float:
        return rospy.get_time()

    for name in core.names:
        def on_odom(msg, name=name) -> None:
            _, eta, nu = state_from_odometry(msg, twist_frame=twist_frame)
            core.on_state(name, eta=eta, nu=nu, now=now())

        def on_status(msg, name=name) -> None:
            try:
                core.on_status(name, json.loads(msg.data))
            except (ValueError, TypeError):
                pass  # not JSON: the vessel's restriction stays as it was

        rospy.Subscriber(topics.of("odom", name), Odometry, on_odom, queue_size=10, tcp_nodelay=True)
        rospy.Subscriber(topics.of("status", name), String, on_status, queue_size=10)

    def on_timer(_event) -> None:
        t = now()
        changed = core.tick(now=t)
        for name, order in changed:
            msg = PoseStamped()
            msg.header.stamp = rospy.Time.from_sec(t) if t > 0 else rospy.Time()
            msg.header.frame_id = "map"
            msg.pose.position.x, msg.pose.position.y = order.goal[0], order.goal[1]
            q = quaternion_from_yaw(order.goal[2])
            msg.pose.orientation.x, msg.pose.orientation.y, msg.pose.orientation.z, msg.pose.orientation.w = q
            goal_pubs[name].publish(msg)
        if changed:
            status_pub.publish(String(json.dumps(core.status(now=t), allow_nan=False)))

    rospy.Timer(rospy.Duration(1.0 / rate_hz), on_timer)
    rospy.spin()
    return 0
