"""The backseat: any :class:`~c3d_asv.control.base.Controller` as a ROS 1 node.

The node subscribes the vessel state (nav_msgs/Odometry, or with ``state_source="gps_imu"`` a
GPS fix, a GPS velocity and an IMU fused by :mod:`c3d_asv.ros.gpsimu`), a goal (geometry_msgs/PoseStamped)
and a retrain trigger (std_msgs/Empty), and publishes the port / starboard thrust commands
(std_msgs/Float32 in [-1, 1] on VRX's ``left_thrust_cmd`` / ``right_thrust_cmd``) and a JSON
status (std_msgs/String). Topic names and rates are in :class:`~c3d_asv.ros.config.BackseatConfig`.

Loop. In ``timer`` mode (default) a timer at ``control_rate_hz`` builds an
:class:`~c3d_asv.vessel.observation.Observation` from the latest valid state (``t`` = the
tick's time, the stamps = the state's) and calls ``controller.command``. In ``event`` mode the
command is computed as soon as each valid state arrives (``t`` = its stamp), which gives the
lowest state-to-command latency and lock-step operation with a simulated frontseat.

Time. The controller's time 0 is the stamp of the first valid state; all times are that
stamp's clock (wall time, or ``/clock`` with ``sim_time``).

Fail-safe (:mod:`c3d_asv.ros.gate`). Without a valid state for ``gate.timeout_s`` (stale,
non-finite, out of order, delayed) -- or without a goal, or when the controller raises or
returns a non-finite command -- the node publishes zero thrust and says why in the status;
it resumes by itself with the next valid state. The check runs at ``watchdog_hz``, so thrust
is zero at most ``timeout_s + 1/watchdog_hz`` after the last valid state.

Goal. The first goal calls ``controller.reset(goal=...)``; a later, different goal calls
``controller.set_goal(goal=...)`` if the controller has it, else ``reset`` again.

Manual retrain. A message on the retrain topic calls ``controller.trigger_retrain(reason=...)``
when the controller has that method (the C3D supervisor); otherwise it is logged and ignored.

New model. A message on the model topic (the path of a model file on the node's computer, e.g.
from ``c3d train`` on the vessel's logs) loads the file (:func:`~c3d_asv.koopman.load_model`:
no code runs from it) and calls ``controller.install_model(model)`` between two control
periods (the C3D supervisor: see :meth:`~c3d_asv.control.supervisor.C3DSupervisor.install_model`).
A file that does not load, a controller that cannot take a model or one busy retraining leaves
everything as it was; the status says why (``last_model_request``).

Status (JSON; published at ``status_rate_hz`` and at once on every fail-safe, resume, goal,
retrain request and controller event): ``t``, ``controller``, ``mode``, ``failsafe`` (bool), ``failsafe_reason``,
``supervisor_state``, ``detector_statistic``, ``model_version`` (from the controller's
``status()`` when it reports them, else null), ``goal``, ``command``, ``state_age_s``,
``states_accepted``, ``states_rejected`` (counts by reason), ``event_counts`` (the controller's
events by kind), ``last_events`` (the latest controller event of each kind, with its detail: e.g.
a retrain decision's errors), ``last_state_stamp`` and ``controller_status`` (the full ``status()``).
"""

from __future__ import annotations

import json
import math
import threading
from collections import Counter
from typing import Any

import numpy as np

from c3d_asv.control.base import Controller, Event, contract_problem
from c3d_asv.errors import C3DInputError
from c3d_asv.ros.config import BackseatConfig
from c3d_asv.ros.gate import StateGate
from c3d_asv.vessel.observation import Observation

__all__ = ["BackseatCore", "run_backseat", "resolve_controller", "STATUS_KEYS"]

#: Keys looked up (in order) in ``controller.status()`` for the status topic's summary fields.
STATUS_KEYS: dict[str, tuple[str, ...]] = {
    "supervisor_state": ("supervisor_state", "state"),
    "detector_statistic": ("detector_statistic", "statistic", "detector_stat"),
    "model_version": ("model_version", "version"),
}


_MAX_EVENTS = 10_000


def _jsonable(value: Any) -> Any:
    if isinstance(value, (str, bool)) or value is None:
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_jsonable(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    return str(value)


class BackseatCore:
    """The backseat's logic without ROS (thread-safe): fail-safe, goal, retrain, commands, status.

    Parameters
    ----------
    controller : Controller
        Any controller following the contract of :mod:`c3d_asv.control.base`.
    config : BackseatConfig
        Settings (the fail-safe, the mode, an initial goal).

    Examples
    --------
    >>> import numpy as np
    >>> from c3d_asv.ros.config import BackseatConfig
    >>> class Hold:
    ...     name = "hold"; events = []
    ...     def reset(self, *, goal): pass
    ...     def command(self, obs): return np.array([0.5, 0.5])
    ...     def status(self): return {}
    >>> core = BackseatCore(controller=Hold(), config=BackseatConfig(goal=(0.0, 0.0, 0.0)))
    >>> core.tick(now=0.0).tolist(), core.failsafe_reason
    ([0.0, 0.0], 'no_state')
    >>> core.on_state(stamp=0.0, eta=np.zeros(3), nu=np.zeros(3), now=0.0)
    >>> core.tick(now=0.1).tolist(), core.tick(now=0.7).tolist(), core.failsafe_reason
    ([0.5, 0.5], [0.0, 0.0], 'stale')
    """

    def __init__(self, *, controller: Controller, config: BackseatConfig) -> None:
        problem = contract_problem(controller)
        if problem is not None:
            raise C3DInputError(f"backseat: not a Controller: {problem}")
        self.controller = controller
        self.config = config
        self.gate = StateGate(settings=config.gate)
        self.events: list[Event] = []
        self.goal: tuple[float, float, float] | None = None
        self.origin: float | None = None
        self.failsafe_reason: str | None = "no_state"
        self.error: str | None = None
        self.command = np.zeros(2)
        self.commands_computed = 0
        self.retrain_requests = 0
        self.last_model_request: dict[str, Any] | None = None
        self.status_dirty = True
        self._latest: tuple[float, np.ndarray, np.ndarray] | None = None
        self._controller_events = 0
        self._last_tick: float | None = None
        self._lock = threading.RLock()
        if config.goal is not None:
            self.set_goal(config.goal, now=0.0)

    # ------------------------------------------------------------------ inputs
    def on_state(self, *, stamp: float, eta: np.ndarray, nu: np.ndarray, now: float) -> str | None:
        """Offer a state (stamp and ``now`` in s on the node's clock); ``None`` if valid, else why not."""
        with self._lock:
            reason = self.gate.offer(stamp=stamp, eta=eta, nu=nu, now=now)
            if reason is None:
                if self.origin is None:
                    self.origin = float(stamp)
                self._latest = (float(stamp), np.asarray(eta, dtype=float).copy(), np.asarray(nu, dtype=float).copy())
            return reason

    def set_goal(self, goal: tuple[float, float, float], *, now: float) -> bool:
        """Set the station-keeping goal ``(x m, y m, psi rad)``; returns False if unchanged or invalid."""
        g = tuple(float(v) for v in goal)
        if len(g) != 3 or not all(math.isfinite(v) for v in g):
            self._event(now, "goal_rejected", {"goal": list(g)})
            return False
        with self._lock:
            if self.goal is not None and all(abs(a - b) <= 1e-9 for a, b in zip(g, self.goal)):
                return False
            setter = getattr(self.controller, "set_goal", None)
            if self.goal is not None and callable(setter):
                setter(goal=g)
            else:
                self.controller.reset(goal=g)
            self.goal = g
            self._event(now, "goal", {"goal": list(g)})
            return True

    def request_retrain(self, *, now: float, reason: str = "manual (ROS)") -> bool:
        """Ask the controller to retrain; returns False when it has no ``trigger_retrain``."""
        with self._lock:
            self.retrain_requests += 1
            trigger = getattr(self.controller, "trigger_retrain", None)
            supported = callable(trigger)
            if supported:
                trigger(reason=reason)
                self._watch_controller_events()
            self._event(now, "retrain_request", {"reason": reason, "supported": supported})
            return supported

    def request_model(self, path: str, *, now: float) -> bool:
        """Load the model file at ``path`` and install it in the controller (``install_model``).

        Returns False, and says why in the event ``model_request`` and the status, when the
        controller has no ``install_model``, the file does not load, or the controller refuses
        it (while retraining; a model without a stabilising LQR): the model in use stays.
        """
        path = str(path)
        install = getattr(self.controller, "install_model", None)
        ok, why = False, None
        if not callable(install):
            why = "the controller cannot install a model"
        else:
            from c3d_asv.koopman import load_model

            try:
                model = load_model(path)  # outside the lock: the control loop keeps its rate
            except (C3DInputError, OSError) as exc:
                why = f"{type(exc).__name__}: {exc}"
            else:
                with self._lock:  # between two control periods
                    try:
                        ok = bool(install(model, reason=f"model file {path}"))
                        why = None if ok else "the model has no stabilising LQR"
                    except C3DInputError as exc:
                        why = str(exc)
                    self._watch_controller_events()
        with self._lock:
            self.last_model_request = {"t": float(now), "path": path, "installed": ok, "reason": why}
            self._event(now, "model_request", {"path": path, "installed": ok, "reason": why})
        return ok

    # ------------------------------------------------------------------ outputs
    def check(self, *, now: float) -> str | None:
        """Update and return the fail-safe reason (``None`` when the controller may run)."""
        with self._lock:
            reason = self.gate.check(now=now)
            if reason is None and self.goal is None:
                reason = "no_goal"
            self._set_failsafe(reason, now)
            return self.failsafe_reason

    def tick(self, *, now: float, event: bool = False) -> np.ndarray:
        """The command to publish at ``now``: the controller's, or zeros in fail-safe.

        Parameters
        ----------
        now : float
            Node clock, s.
        event : bool
            True when called on a state's arrival (``event`` mode): the observation's ``t`` is
            the state's stamp rather than ``now``.
        """
        with self._lock:
            if self.check(now=now) is not None:
                self.command = np.zeros(2)
                return self.command.copy()
            if not event and self._last_tick is not None and now < self._last_tick + 0.5 * self.config.control_dt:
                # a timer can fire twice at one instant of simulated time: one control step per period
                return self.command.copy()
            if not event:
                self._last_tick = now
            stamp, eta, nu = self._latest
            # event mode: the state's own time; timer mode: the tick's (strictly increasing even
            # when a state stamped slightly ahead of this node's clock arrived before the tick)
            t_rel = (stamp if event else now) - self.origin
            s_rel = stamp - self.origin
            obs = Observation(t=t_rel, eta=eta.copy(), nu=nu.copy(), pose_stamp=s_rel, velocity_stamp=s_rel)
            try:
                a = np.asarray(self.controller.command(obs), dtype=float)
            except Exception as exc:  # a controller bug must not leave the thrusters running
                self.error = f"{type(exc).__name__}: {exc}"
                self._set_failsafe("controller_error", now)
                self.command = np.zeros(2)
                return self.command.copy()
            if a.shape != (2,) or not np.all(np.isfinite(a)):
                self.error = f"controller returned {a.tolist()!r}"
                self._set_failsafe("controller_output", now)
                self.command = np.zeros(2)
                return self.command.copy()
            self.commands_computed += 1
            self.command = np.clip(a, -1.0, 1.0)
            self._watch_controller_events()
            return self.command.copy()

    def status(self, *, now: float) -> dict[str, Any]:
        """The status dict published as JSON (see the module docstring)."""
        with self._lock:
            try:
                cstatus = dict(self.controller.status())
            except Exception as exc:  # noqa: BLE001 - the status must always be published
                cstatus = {"error": f"{type(exc).__name__}: {exc}"}
            out: dict[str, Any] = {
                "t": now,
                "controller": getattr(self.controller, "name", type(self.controller).__name__),
                "mode": self.config.mode,
                "failsafe": self.failsafe_reason is not None,
                "failsafe_reason": self.failsafe_reason,
            }
            for key, candidates in STATUS_KEYS.items():
                out[key] = next((cstatus[c] for c in candidates if c in cstatus), None)
            out.update(
                goal=list(self.goal) if self.goal is not None else None,
                command=self.command.tolist(),
                state_age_s=self.gate.age(now=now),
                last_state_stamp=self.gate.last_valid_stamp,
                states_accepted=self.gate.accepted,
                states_rejected=dict(self.gate.rejected),
                commands_computed=self.commands_computed,
                retrain_requests=self.retrain_requests,
                last_model_request=self.last_model_request,
                error=self.error,
                event_counts=dict(Counter(e.kind for e in getattr(self.controller, "events", []))),
                last_events=self._last_events(),
                controller_status=cstatus,
            )
            self.status_dirty = False
            return _jsonable(out)

    # ------------------------------------------------------------------ internals
    def _last_events(self) -> dict[str, Any]:
        """The latest controller event of each kind: ``{kind: {"t": s, "detail": ...}}``."""
        out: dict[str, Any] = {}
        for e in reversed(getattr(self.controller, "events", [])):
            if e.kind not in out:
                out[e.kind] = {"t": e.t, "detail": e.detail}
        return out

    def _watch_controller_events(self) -> None:
        n = len(getattr(self.controller, "events", ()))
        if n != self._controller_events:  # a detection, retrain or swap: publish the status now
            self._controller_events = n
            self.status_dirty = True

    def _set_failsafe(self, reason: str | None, now: float) -> None:
        if reason == self.failsafe_reason:
            return
        if reason is None:
            self._event(now, "resume", {"after": self.failsafe_reason})
            self.error = None
        else:
            self._event(now, "failsafe", {"reason": reason})
        self.failsafe_reason = reason

    def _event(self, now: float, kind: str, detail: dict) -> None:
        self.events.append(Event(float(now), kind, detail))
        if len(self.events) > _MAX_EVENTS:  # a long run keeps the most recent ones
            del self.events[: len(self.events) - _MAX_EVENTS // 2]
        self.status_dirty = True


# ---------------------------------------------------------------------------------- controllers
def resolve_controller(spec: str, *, plant=None, realtime: bool = True, detector_weather: str | None = None,
                       velocity_lowpass_s: float | None = None, settings=None,
                       detector_logs: str | None = None, scenario=None) -> Controller:
    """Build a controller from a name or from ``"package.module:function"``.

    Parameters
    ----------
    spec : str
        A name known to :func:`c3d_asv.control.factory.make_controller` (``pid``,
        ``c3d-nominal``, ``c3d``, ``oracle``), or ``"package.module:function"``, a factory
        called as ``c3d run`` and ``c3d reproduce --add-controller`` call it:
        ``function(name, *, scenario, plant, seed, quick)`` with ``name`` the function's name,
        ``scenario`` the backseat's (None without ``--scenario``), ``plant`` as below,
        ``seed=0`` and ``quick=False``. What it returns must have the Controller contract
        (:class:`~c3d_asv.control.base.Controller`), checked before the node starts.
    scenario : Scenario, optional
        The backseat's ``--scenario`` (for a fleet file, its ``--vessel``'s), given to a
        ``package.module:function`` factory.
    plant : Plant, optional
        What the factory needs to know about the vessel: its ``control_dt`` and nominal
        ``base_params`` (the backseat passes the scenario's simulator, or a default WAM-V 16
        one). The backseat never steps it; ``oracle`` therefore knows only the vessel as it is
        at the start (it cannot see changes of a real or remote vessel).
    realtime : bool
        For the C3D supervisor: retrain with a wall-clock budget without blocking the loop
        (``SupervisorParams.deterministic=False``), as on a boat.
    detector_weather : {"tuning", "operating"}, optional
        ``DetectorCalibration.weather`` of ``c3d`` (``"operating"``: calibrated in the
        environment of ``plant``; None: that of ``settings``).
    velocity_lowpass_s : float, optional
        ``CascadeParams.velocity_lowpass_s`` of the cascade controllers, s (0: off; None: that
        of ``settings``).
    detector_logs : str, optional
        ``DetectorCalibration.logs`` of ``c3d``: a transition file of the boat's own nominal
        operation, on which the residual test's thresholds are calibrated (None: that of
        ``settings``).
    settings : ControllerSettings, optional
        Settings to start from (default: the defaults; the backseat passes those of its
        scenario file's ``[controller.*]`` tables).

    Raises
    ------
    C3DInputError
        If the spec cannot be imported or built, or the result is not a Controller.
    """
    import dataclasses

    if ":" in spec:
        if plant is None:
            from c3d_asv.vessel import Simulator

            plant = Simulator()
        from c3d_asv.experiments.study import make_own_controller

        controller = make_own_controller(spec, spec.partition(":")[2], scenario=scenario, plant=plant, seed=0,
                                         quick=False, what=f"--controller {spec}")
    else:
        try:
            from c3d_asv.control.factory import ControllerSettings, make_controller
        except ImportError as exc:
            raise C3DInputError(f"--controller {spec!r}: the controller factory is unavailable ({exc})") from None
        if plant is None:
            from c3d_asv.vessel import Simulator

            plant = Simulator()
        settings = ControllerSettings() if settings is None else settings
        if realtime and dataclasses.is_dataclass(getattr(settings, "supervisor", None)):
            settings = dataclasses.replace(settings,
                                           supervisor=dataclasses.replace(settings.supervisor, deterministic=False))
        settings = settings.with_options(detector_weather=detector_weather, detector_logs=detector_logs,
                                         velocity_lowpass_s=velocity_lowpass_s)
        controller = make_controller(spec, plant=plant, settings=settings)
        _warm_up(controller, control_dt=float(getattr(plant, "control_dt", 0.1)))
    if not isinstance(controller, Controller):
        raise C3DInputError(f"--controller {spec!r}: built a {type(controller).__name__}, not a Controller")
    return controller


def _warm_up(controller, *, control_dt: float, steps: int = 3) -> None:
    """A few commands on a made-up state, then a reset, before any subscription.

    The first call of the compiled kernels (lifting, detector, simulator-side numba code)
    compiles or loads them, about 2.5 s on a fresh install: done here, the node's first real
    states are answered at once instead of being lost to the compilation.
    """
    from c3d_asv.vessel.observation import Observation

    controller.reset(goal=(10.0, 5.0, 0.5))
    for k in range(steps):
        t = k * control_dt
        controller.command(Observation(t, np.zeros(3), np.array([0.1, 0.0, 0.0]), t, t))
    controller.reset(goal=(0.0, 0.0, 0.0))


# ---------------------------------------------------------------------------------- the node
class _Clock:
    """ROS times as float seconds relative to a whole second taken at start (keeps precision)."""

    def __init__(self, rospy) -> None:
        self._rospy = rospy
        self.ref: int | None = None

    def seconds(self, stamp) -> float:
        if self.ref is None and stamp.secs > 0:  # simulated time reads 0 until the first /clock
            self.ref = int(stamp.secs)
        return float(stamp.secs - (self.ref or 0)) + 1e-9 * float(stamp.nsecs)

    def now(self) -> float:
        """The node's clock, s; NaN while it does not run (simulated time before the first /clock)."""
        t = self._rospy.get_rostime()
        if t.secs == 0 and t.nsecs == 0:
            return math.nan
        return self.seconds(t)


def run_backseat(controller: Controller, config: BackseatConfig, *, master_timeout_s: float = 10.0) -> int:
    """Run the backseat node until ROS shuts down (SIGINT); returns the exit code.

    Parameters
    ----------
    controller : Controller
        The controller to wrap.
    config : BackseatConfig
        Topics, rates, fail-safe, mode.
    master_timeout_s : float
        How long to wait for the ROS master before giving up, s.

    Raises
    ------
    RosUnavailableError
        ROS 1 is not installed (one-line hint).
    C3DInputError
        No master answered within ``master_timeout_s``.
    """
    from c3d_asv.ros.runtime import init_node, require_ros, sync_publisher

    rospy = require_ros()
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry
    from std_msgs.msg import Empty, Float32, String

    from c3d_asv.ros.convert import state_from_odometry, yaw_from_quaternion

    core = BackseatCore(controller=controller, config=config)
    init_node(config.node_name, sim_time=config.sim_time, timeout_s=master_timeout_s)
    clock = _Clock(rospy)
    topics = config.topics
    left = sync_publisher(topics.left_cmd, data_class=Float32)  # synchronous sends, no hand-off to a queue thread
    right = sync_publisher(topics.right_cmd, data_class=Float32)
    status_pub = rospy.Publisher(topics.status, String, queue_size=10, latch=True)
    publish_lock = threading.Lock()
    last_pub = [-math.inf]

    def publish(cmd: np.ndarray, now: float) -> None:
        with publish_lock:
            left.publish(Float32(float(cmd[0])))
            right.publish(Float32(float(cmd[1])))
            last_pub[0] = now

    def publish_status(now: float) -> None:
        status_pub.publish(String(json.dumps(core.status(now=now), allow_nan=False)))

    def on_odom(msg) -> None:
        now = clock.now()
        _, eta, nu = state_from_odometry(msg, twist_frame=config.twist_frame)
        stamp = clock.seconds(msg.header.stamp)
        if core.on_state(stamp=stamp, eta=eta, nu=nu, now=now) is None and config.mode == "event":
            publish(core.tick(now=now, event=True), now)
        if core.status_dirty:
            publish_status(now)

    def on_goal(msg) -> None:
        q = msg.pose.orientation
        goal = (msg.pose.position.x, msg.pose.position.y, yaw_from_quaternion(q.x, q.y, q.z, q.w))
        now = clock.now()
        if not all(math.isfinite(v) for v in goal):
            rospy.logwarn(f"c3d backseat: goal {goal} rejected (not finite)")
        core.set_goal(goal, now=now)
        publish_status(now)

    def on_retrain(_msg) -> None:
        now = clock.now()
        if not core.request_retrain(now=now):
            rospy.logwarn(f"c3d backseat: controller {controller.name!r} cannot retrain; request ignored")
        publish_status(now)

    def on_model(msg) -> None:
        now = clock.now()
        if not core.request_model(msg.data, now=now):
            rospy.logwarn(f"c3d backseat: model {msg.data!r} not installed: {core.last_model_request['reason']}")
        publish_status(now)

    def on_control(_event) -> None:
        now = clock.now()
        publish(core.tick(now=now), now)
        if core.status_dirty:
            publish_status(now)

    def on_watchdog(_event) -> None:
        now = clock.now()
        was = core.failsafe_reason
        reason = core.check(now=now)
        if reason is not None and (was is None or (config.mode == "event"
                                                   and now - last_pub[0] >= config.control_dt - 1e-6)):
            publish(np.zeros(2), now)  # at once on entering fail-safe (event mode: then at the control rate)
        if core.status_dirty:
            publish_status(now)

    def on_status(_event) -> None:
        publish_status(clock.now())

    if config.state_source == "odometry":
        rospy.Subscriber(topics.odom, Odometry, on_odom, queue_size=10, tcp_nodelay=True)
        state_topics = topics.odom
    else:
        from geometry_msgs.msg import Vector3Stamped
        from sensor_msgs.msg import Imu, NavSatFix

        from c3d_asv.ros.gpsimu import Datum, GpsImuFusion

        fusion = GpsImuFusion(datum=Datum(*config.datum) if config.datum is not None else None,
                              max_spread_s=config.gate.timeout_s)

        def offer(state) -> None:  # a fused state (or None) from one of the three streams
            now = clock.now()
            if state is not None:
                stamp, eta, nu = state
                if core.on_state(stamp=stamp, eta=eta, nu=nu, now=now) is None and config.mode == "event":
                    publish(core.tick(now=now, event=True), now)
            if core.status_dirty:
                publish_status(now)

        def on_fix(msg) -> None:
            offer(fusion.on_fix(stamp=clock.seconds(msg.header.stamp), lat_deg=msg.latitude, lon_deg=msg.longitude))

        def on_vel(msg) -> None:
            offer(fusion.on_velocity(stamp=clock.seconds(msg.header.stamp), east=msg.vector.x, north=msg.vector.y))

        def on_imu(msg) -> None:
            q = msg.orientation
            offer(fusion.on_imu(stamp=clock.seconds(msg.header.stamp), q=(q.x, q.y, q.z, q.w),
                                r=msg.angular_velocity.z))

        rospy.Subscriber(topics.gps_fix, NavSatFix, on_fix, queue_size=10, tcp_nodelay=True)
        rospy.Subscriber(topics.gps_vel, Vector3Stamped, on_vel, queue_size=10, tcp_nodelay=True)
        rospy.Subscriber(topics.imu, Imu, on_imu, queue_size=10, tcp_nodelay=True)
        state_topics = f"{topics.gps_fix} + {topics.gps_vel} + {topics.imu}"
    rospy.Subscriber(topics.goal, PoseStamped, on_goal, queue_size=10)
    rospy.Subscriber(topics.retrain, Empty, on_retrain, queue_size=10)
    rospy.Subscriber(topics.model, String, on_model, queue_size=2)
    timers = [rospy.Timer(rospy.Duration(1.0 / config.watchdog_hz), on_watchdog),
              rospy.Timer(rospy.Duration(1.0 / config.status_rate_hz), on_status)]
    if config.mode == "timer":
        timers.append(rospy.Timer(rospy.Duration(config.control_dt), on_control))

    def on_shutdown() -> None:
        for tm in timers:
            tm.shutdown()
        try:
            publish(np.zeros(2), clock.now())
        except Exception:  # noqa: BLE001 - best effort while ROS goes down
            pass

    rospy.on_shutdown(on_shutdown)
    rospy.loginfo(f"c3d backseat: {controller.name} in {config.mode} mode, state {state_topics}")
    rospy.spin()
    close = getattr(controller, "close", None)
    if callable(close):
        close()
    return 0
