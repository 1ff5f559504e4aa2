"""Detection delay and false alarms per hour, on simulated streams with known change times.

Streams come from the simulator (:class:`c3d_asv.vessel.Simulator`) with a scenario's vessel,
environment and sensors (default: the built-in ``nominal`` scenario, i.e. the paper's sensor
noise), excited by the random walk (:class:`c3d_asv.excitation.RandomWalk`) or driven by a
station-keeping controller. Changes are the scenario changes of a given kind, moved to the
stream's change time (default: the three changes of the built-in ``motor_rudder_load``
scenario, one at a time: starboard motor efficiency 0.8, starboard thruster angle 18 deg,
100 kg load).

Conventions
-----------
- Update ``k`` feeds the transition from ``nu[k]`` (time ``t[k]``) to ``nu[k + 1]``; an alarm
  at update ``k`` is raised at time ``t[k + 1]``, when that sample exists.
- Detection delay = alarm time - change time, for the first alarm at or after the change
  (``inf`` if none before the stream ends). An alarm before the change is an early alarm
  (counted separately).
- False alarms = rising edges of ``drift_detected`` on nominal streams (an alarm that stays
  raised for several updates counts once), per hour of warm monitoring.
- Every detector runs on every stream from the same starting state (a copy of a primed
  template), so streams do not leak into each other.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from c3d_asv.errors import C3DInputError

__all__ = [
    "CHANGE_KINDS",
    "Stream",
    "scenario_changes",
    "excited_stream",
    "station_keeping_stream",
    "run_stream",
    "StreamResult",
    "evaluate",
    "EvaluationSummary",
    "nominal_model_controller",
    "matched_filter_delay",
    "matched_filter_reference",
]

#: Change kinds evaluated, and the vessel change class each maps to.
CHANGE_KINDS = {"motor_efficiency": "motor_efficiency", "rudder": "thruster_angle", "load": "added_load"}


@dataclass(frozen=True)
class Stream:
    """A recorded stream for the detectors.

    Attributes
    ----------
    nu : numpy.ndarray, shape (T + 1, 3)
        Measured velocity ``(u, v, r)``, m/s, m/s, rad/s.
    a : numpy.ndarray, shape (T, 2)
        Commands ``(a_port, a_starboard)``; ``a[k]`` applied between ``nu[k]`` and ``nu[k+1]``.
    tracking_error : numpy.ndarray, shape (T,)
        Inner-loop velocity tracking error at each step (0 under pure excitation).
    t : numpy.ndarray, shape (T + 1,)
        Times of ``nu``, s.
    change_time_s : float or None
        When the change was applied, s (``None`` for a nominal stream).
    kind : str
        ``"nominal"`` or a key of :data:`CHANGE_KINDS`.
    seed : int
        Simulator seed.
    mode : str
        ``"excitation"`` or ``"station_keeping"``.
    """

    nu: np.ndarray
    a: np.ndarray
    tracking_error: np.ndarray
    t: np.ndarray
    change_time_s: float | None
    kind: str
    seed: int
    mode: str = "excitation"

    @property
    def dt(self) -> float:
        """Sample period, s."""
        return float(self.t[1] - self.t[0])

    @property
    def hours(self) -> float:
        """Duration, h."""
        return float(self.t[-1] - self.t[0]) / 3600.0

    def as_pair(self) -> tuple[np.ndarray, np.ndarray]:
        """``(nu, a)`` for priming or calibration."""
        return self.nu, self.a

    def as_triple(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(nu, a, tracking_error)`` for calibration."""
        return self.nu, self.a, self.tracking_error


def _load(scenario):
    from c3d_asv.experiments.scenario import Scenario, load_scenario

    return scenario if isinstance(scenario, Scenario) else load_scenario(scenario)


def scenario_changes(*, kind: str, time_s: float, scenario="motor_rudder_load") -> tuple:
    """The scenario's changes of one kind (key of :data:`CHANGE_KINDS`), moved to ``time_s``."""
    if kind not in CHANGE_KINDS:
        raise C3DInputError(f"kind: must be one of {', '.join(CHANGE_KINDS)}; got {kind!r}")
    sc = _load(scenario)
    found = tuple(dataclasses.replace(c, time_s=float(time_s)) for c in sc.changes
                  if c.kind == CHANGE_KINDS[kind])
    if not found:
        raise C3DInputError(f"scenario {sc.name!r} has no change of kind {CHANGE_KINDS[kind]!r}")
    return found


def _stream_plant(scenario, *, kind: str, change_time_s: float | None, change_scenario):
    """The scenario and its plant with the change ``kind`` at ``change_time_s`` (none for "nominal")."""
    sc = _load(scenario)
    changes = ()
    if kind != "nominal":
        if change_time_s is None:
            raise C3DInputError("change_time_s: required for a change stream")
        changes = scenario_changes(kind=kind, time_s=change_time_s, scenario=change_scenario)
    return sc, _plant(sc, changes)


def _plant(sc, changes):
    from c3d_asv.vessel import Simulator

    if sc.params is None:
        raise C3DInputError(f"scenario {sc.name!r}: its vessel is a plant of your own ({sc.plant_path}); a detection "
                            f"stream puts the project's changes on the built-in simulator, which needs its parameters")
    return Simulator(params=sc.params, physics_dt=sc.physics_dt, control_dt=sc.control_dt,
                     environment=sc.environment, sensors=sc.sensors, changes=changes)


def excited_stream(*, seed: int, duration_s: float, kind: str = "nominal",
                   change_time_s: float | None = None, excitation=None,
                   scenario="nominal", change_scenario="motor_rudder_load") -> Stream:
    """Simulate the vessel under random-walk excitation, optionally with a change.

    Parameters
    ----------
    seed : int
        Simulator seed; the excitation uses ``seed + 1_000_003``.
    duration_s : float
        Length, s.
    kind : str
        ``"nominal"`` or a key of :data:`CHANGE_KINDS`.
    change_time_s : float, optional
        Change time, s (required for a change).
    excitation : RandomWalk, optional
        Excitation (default :class:`~c3d_asv.excitation.RandomWalk()`).
    scenario : str or Scenario
        Vessel, environment, sensors and control period.
    change_scenario : str or Scenario
        Where the changes come from.
    """
    from c3d_asv.excitation import RandomWalk

    sc, plant = _stream_plant(scenario, kind=kind, change_time_s=change_time_s, change_scenario=change_scenario)
    n = int(round(duration_s / plant.control_dt))
    ex = excitation if excitation is not None else RandomWalk()
    a = ex.generate(n_steps=n, control_dt=plant.control_dt, seed=int(seed) + 1_000_003)
    obs = plant.reset(seed=int(seed), initial_pose=sc.initial_pose)
    nu = np.empty((n + 1, 3))
    t = np.empty(n + 1)
    nu[0], t[0] = obs.nu, obs.t
    for k in range(n):
        obs = plant.step(a[k])
        nu[k + 1], t[k + 1] = obs.nu, obs.t
    return Stream(nu=nu, a=a, tracking_error=np.zeros(n), t=t,
                  change_time_s=None if kind == "nominal" else float(change_time_s),
                  kind=kind, seed=int(seed))


class _FrozenPlantView:
    """What the oracle needs from a plant, frozen at the nominal configuration."""

    def __init__(self, plant) -> None:
        from c3d_asv.vessel import Configuration

        self.base_params = plant.base_params
        self.configuration = Configuration()
        self.control_dt = plant.control_dt
        self.delay_steps = plant.delay_steps
        self.physics_dt = plant.physics_dt


def nominal_model_controller(plant):
    """A cascade on the *nominal* true model (it does not learn of changes).

    The oracle controller (:class:`c3d_asv.control.oracle.OracleController`) given a view of
    the plant frozen at its nominal configuration: it keeps station well until the plant
    changes, like the paper's nominal C3D before its detector fires.
    """
    from c3d_asv.control.oracle import OracleController

    return OracleController(plant=_FrozenPlantView(plant))


def station_keeping_stream(*, seed: int, duration_s: float, kind: str = "nominal",
                           change_time_s: float | None = None,
                           controller_factory: Callable | None = None,
                           scenario="nominal", change_scenario="motor_rudder_load",
                           settle_s: float = 0.0) -> Stream:
    """Simulate station keeping at the scenario's goal, optionally with a change.

    Parameters
    ----------
    seed, duration_s, kind, change_time_s, scenario, change_scenario
        As for :func:`excited_stream`.
    controller_factory : callable, optional
        ``plant -> Controller`` whose ``status()["tracking_error"]`` is the inner-loop
        tracking error (default :func:`nominal_model_controller`).
    settle_s : float
        Seconds simulated before the stream starts recording (the approach to the goal);
        ``change_time_s`` counts from the start of the simulation.
    """
    sc, plant = _stream_plant(scenario, kind=kind, change_time_s=change_time_s, change_scenario=change_scenario)
    ctrl = (controller_factory or nominal_model_controller)(plant)
    ctrl.reset(goal=sc.goal)
    obs = plant.reset(seed=int(seed), initial_pose=sc.initial_pose)
    n_settle = int(round(settle_s / plant.control_dt))
    n = int(round(duration_s / plant.control_dt))
    for _ in range(n_settle):
        obs = plant.step(ctrl.command(obs))
    nu = np.empty((n + 1, 3))
    t = np.empty(n + 1)
    a = np.empty((n, 2))
    e = np.empty(n)
    nu[0], t[0] = obs.nu, obs.t
    for k in range(n):
        a[k] = ctrl.command(obs)
        e[k] = float(ctrl.status().get("tracking_error", 0.0))
        obs = plant.step(a[k])
        nu[k + 1], t[k + 1] = obs.nu, obs.t
    e = np.where(np.isfinite(e), np.abs(e), 0.0)
    return Stream(nu=nu, a=a, tracking_error=e, t=t,
                  change_time_s=None if kind == "nominal" else float(change_time_s),
                  kind=kind, seed=int(seed), mode="station_keeping")


@dataclass(frozen=True)
class StreamResult:
    """One detector on one stream.

    Attributes
    ----------
    alarms_s : tuple of float
        Times of the alarms (rising edges), s.
    delay_s : float
        First alarm at or after the change minus the change time, s (``inf`` if missed,
        ``nan`` for a nominal stream).
    early_alarms : int
        Alarms before the change (change streams) or all alarms (nominal streams).
    warm_hours : float
        Time during which the detector could alarm, h.
    updates : int
        Updates made.
    update_s : float
        Wall time spent in ``update``, s.
    """

    alarms_s: tuple[float, ...]
    delay_s: float
    early_alarms: int
    warm_hours: float
    updates: int
    update_s: float


def run_stream(template, stream: Stream, *, copy_template: bool = True,
               record: bool = False) -> tuple[StreamResult, dict]:
    """Run (a copy of) ``template`` over ``stream``.

    Parameters
    ----------
    template : detector
        Any object with ``update(nu_k, a_k, nu_next, tracking_error)``, ``drift_detected``
        and ``warmed_up`` (the composite, its tests, the baselines).
    stream : Stream
        The data.
    copy_template : bool
        Run a deep copy (the template is left untouched).
    record : bool
        Also return per-update traces (``decision``, ``ratio``, ``threshold``...).
    """
    det = copy.deepcopy(template) if copy_template else template
    nu, a, e, t = stream.nu, stream.a, stream.tracking_error, stream.t
    T = a.shape[0]
    alarms: list[float] = []
    prev = False
    warm = 0
    traces: dict[str, list] = {"t": [], "decision": [], "ratio": [], "warm": []}
    elapsed = 0.0
    clock = time.perf_counter
    for k in range(T):
        t0 = clock()
        det.update(nu[k], a[k], nu[k + 1], float(e[k]))
        elapsed += clock() - t0
        hit = det.drift_detected
        if det.warmed_up:
            warm += 1
        if hit and not prev:
            alarms.append(float(t[k + 1]))
        prev = hit
        if record:
            traces["t"].append(float(t[k + 1]))
            traces["decision"].append(float(getattr(det, "decision_statistic", math.nan)))
            traces["ratio"].append(float(getattr(det, "ratio", math.nan)))
            traces["warm"].append(bool(det.warmed_up))
    tc = stream.change_time_s
    if tc is None:
        delay = math.nan
        early = len(alarms)
    else:
        after = [x for x in alarms if x >= tc - 1e-9]
        delay = (after[0] - tc) if after else math.inf
        early = len(alarms) - len(after)
    result = StreamResult(tuple(alarms), float(delay), int(early), warm * stream.dt / 3600.0, T, elapsed)
    if record:
        traces["threshold"] = float(getattr(det, "threshold", math.nan))
    return result, (traces if record else {})


@dataclass(frozen=True)
class EvaluationSummary:
    """Delays and false alarms of one detector.

    Attributes
    ----------
    delays_s : dict
        Median detection delay per change kind, s (``inf`` if at least half were missed).
    delays_all_s : dict
        Every delay per change kind, s.
    missed : dict
        Number of missed changes per kind (no alarm before the stream ended).
    early_alarms : int
        Alarms before the change on change streams.
    false_alarms : int
        Alarms on nominal streams.
    nominal_hours : float
        Warm monitoring time on nominal streams, h.
    false_alarms_per_hour : float
    update_us : float
        Mean wall time per update, microseconds.
    """

    delays_s: dict
    delays_all_s: dict
    missed: dict
    early_alarms: int
    false_alarms: int
    nominal_hours: float
    false_alarms_per_hour: float
    update_us: float

    def to_dict(self) -> dict:
        """JSON-serialisable (``inf`` becomes the string ``"inf"``)."""

        def clean(v):
            if isinstance(v, float) and math.isinf(v):
                return "inf"
            if isinstance(v, float) and math.isnan(v):
                return None
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple)):
                return [clean(x) for x in v]
            return v

        return clean(dataclasses.asdict(self))


def _median(values: Sequence[float]) -> float:
    if not values:
        return math.nan
    return float(np.median(np.asarray(values, dtype=float)))


def evaluate(template, *, change_streams: Sequence[Stream], nominal_streams: Sequence[Stream]) -> EvaluationSummary:
    """Run ``template`` (copied per stream) on change and nominal streams and summarise."""
    delays: dict[str, list[float]] = {}
    missed: dict[str, int] = {}
    early = 0
    updates = 0
    wall = 0.0
    for s in change_streams:
        r, _ = run_stream(template, s)
        delays.setdefault(s.kind, []).append(round(r.delay_s, 6))
        missed[s.kind] = missed.get(s.kind, 0) + (1 if math.isinf(r.delay_s) else 0)
        early += r.early_alarms
        updates += r.updates
        wall += r.update_s
    fa = 0
    hours = 0.0
    for s in nominal_streams:
        r, _ = run_stream(template, s)
        fa += r.early_alarms
        hours += r.warm_hours
        updates += r.updates
        wall += r.update_s
    return EvaluationSummary(
        delays_s={k: round(_median(v), 3) for k, v in delays.items()},
        delays_all_s=delays,
        missed=missed,
        early_alarms=early,
        false_alarms=fa,
        nominal_hours=round(hours, 4),
        false_alarms_per_hour=round(fa / hours, 4) if hours > 0 else math.nan,
        update_us=round(1e6 * wall / max(updates, 1), 3),
    )


def matched_filter_delay(*, seed: int, kind: str, change_time_s: float, duration_s: float,
                         snr: float = 5.0, excitation=None, scenario="nominal",
                         change_scenario="motor_rudder_load") -> float:
    """Reference delay of an ideal detector that knows the nominal and the changed vessel.

    The stream of :func:`excited_stream` is simulated twice with the same seed and
    commands, with and without the change; the true velocities differ by
    :math:`\\delta_k`. A matched filter for that known signature, on measurements with the
    scenario's sensor noise :math:`\\sigma` (per channel), has a signal-to-noise ratio
    :math:`\\sqrt{\\sum_{j \\le k} \\|\\delta_j / \\sigma\\|^2}` at step k. The returned delay is
    when it first reaches ``snr`` (5 by default, about what a false-alarm rate below one per
    hour at 10 Hz requires). This is a reference, not a bound for detectors that do not know
    the change: they must also search over changes and learn the nominal model from data.

    Returns
    -------
    float
        Seconds after the change (``inf`` if never reached within ``duration_s``).
    """
    from c3d_asv.excitation import RandomWalk

    sc = _load(scenario)
    plants = [_plant(sc, ()), _plant(sc, scenario_changes(kind=kind, time_s=change_time_s,
                                                          scenario=change_scenario))]
    n = int(round(duration_s / plants[0].control_dt))
    ex = excitation if excitation is not None else RandomWalk()
    a = ex.generate(n_steps=n, control_dt=plants[0].control_dt, seed=int(seed) + 1_000_003)
    truths = []
    for plant in plants:
        plant.reset(seed=int(seed), initial_pose=sc.initial_pose)
        rows = np.empty((n, 3))
        times = np.empty(n)
        for k in range(n):
            plant.step(a[k])
            rows[k] = plant.truth.nu
            times[k] = plant.truth.t
        truths.append(rows)
    return _snr_delay(truths[0], truths[1], times, sensors=sc.sensors, change_time_s=change_time_s, snr=snr)


def _snr_delay(nominal_nu: np.ndarray, changed_nu: np.ndarray, times: np.ndarray, *, sensors,
               change_time_s: float, snr: float) -> float:
    """Seconds from ``change_time_s`` until the matched filter's SNR reaches ``snr`` (``inf``: never)."""
    sigma = np.array([sensors.velocity_std_mps, sensors.velocity_std_mps, sensors.yaw_rate_std_radps])
    sigma = np.where(sigma > 0, sigma, 1e-12)
    dev = (changed_nu - nominal_nu) / sigma
    cum = np.sqrt(np.cumsum(np.sum(dev * dev, axis=1)))
    hit = np.nonzero(cum >= snr)[0]
    return float(times[hit[0]] - change_time_s) if hit.size else math.inf


def matched_filter_reference(*, scenario, seed: int, commands: np.ndarray, true_nu: np.ndarray,
                             times: np.ndarray, snr: float = 5.0, weather_seed: int | None = None) -> float | None:
    """The delay of an ideal detector that knows the change, on a run's own commands.

    A run of ``scenario`` (built-in simulator) with ``seed`` applied ``commands[k]`` from
    ``times[k]`` and its vessel's true velocities were ``true_nu[k]``. The same commands are
    replayed, from the same seed, on the vessel as launched (the scenario's changes at
    ``t <= 0`` kept, those during the run left out, no sensor fault); the true velocities
    then differ by :math:`\\delta_k`, zero until the first change during the run. As in
    :func:`matched_filter_delay`, a matched filter for that known signature, on measurements
    with the scenario's sensor noise, has the SNR
    :math:`\\sqrt{\\sum_{j \\le k} \\|\\delta_j / \\sigma\\|^2}`; the returned delay is the time
    from the first change during the run until it reaches ``snr``. A detector that does not
    know the change (nor the gusts and waves the replay shares with the run) cannot be
    expected to be faster without false alarms: the figure says how much of a detection delay
    the data themselves impose, for the commands the controller chose. Later changes add to
    the divergence.

    Parameters
    ----------
    scenario : Scenario
        The run's scenario; its vessel must be the built-in simulator.
    seed : int
        The run's seed.
    commands : ndarray (K, 2)
        Commands applied from each of ``times``, in [-1, 1].
    true_nu : ndarray (K, 3)
        The run's true body velocities at ``times``, m/s and rad/s.
    times : ndarray (K,)
        Sample times, s.
    snr : float
        Signal-to-noise ratio at which the filter decides (5: about what a false-alarm rate
        below one per hour at 10 Hz requires).
    weather_seed : int, optional
        The run's plant's ``weather_seed`` (a fleet's vessels share one).

    Returns
    -------
    float or None
        Seconds after the first change during the run (``inf`` if the SNR is not reached before
        the run ends); None when the scenario has no change during the run, its vessel is a
        plant of one's own, or the replay does not reproduce the run before the change (a plant
        whose noise depends on the commands' history).
    """
    sc = scenario
    times = np.asarray(times, dtype=float)
    if sc.params is None or times.size == 0:
        return None
    during = [c.time_s for c in sc.changes if 0.0 < c.time_s <= times[-1]]
    if not during:
        return None
    first = min(during)
    launched = dataclasses.replace(sc, changes=tuple(c for c in sc.changes if c.time_s <= 0.0))
    plant = launched.make_plant(faults=False, weather_seed=weather_seed)
    plant.reset(seed=int(seed), initial_pose=sc.initial_pose)
    nominal = np.empty((times.size, 3))
    for k in range(times.size):
        nominal[k] = plant.truth.nu
        if k + 1 < times.size:
            plant.step(np.asarray(commands[k], dtype=float))
    before = times < first - 1e-9
    if before.any() and float(np.max(np.abs(nominal[before] - np.asarray(true_nu)[before]))) > 1e-9:
        return None
    return _snr_delay(nominal, np.asarray(true_nu, dtype=float), times, sensors=sc.sensors,
                      change_time_s=first, snr=snr)
