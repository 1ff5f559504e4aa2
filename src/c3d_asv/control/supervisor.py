"""The C3D supervisor: Algorithm 1 of the paper as a Controller.

State machine (``state`` in :meth:`C3DSupervisor.status`)::

    STATION_KEEPING --alarm or trigger_retrain()--> EXCITING --excitation_s--> RETRAINING
          ^                                                                        |
          +-- new model accepted (swap, reset integrator; detector relearns) ------+
          +-- new model rejected (keep the old one; detector relearns) ------------+

- ``STATION_KEEPING``: the cascade (outer loop, lift, LQR) on the current model; the change
  point detector is fed every step with ``(nu_{k-1}, a_{k-1}, nu_k)`` and the tracking error
  (only fresh velocity samples: a held one, whose stamp did not advance, or one repeated bit
  for bit, is a break).
- ``EXCITING``: the random walk drives the thrusters for ``excitation_s`` seconds and the
  measured transitions are recorded (Algorithm 1: "Collect dataset D_retrain using random walk").
- ``RETRAINING``: a background thread makes candidate models from the new data while the
  loop keeps station with the *old* model (the loop never waits for training). By default
  (``adaptation="refit"``) the lifting is kept and ``A, B, d`` are recomputed in closed form
  on the new data with the nominal data as a down-weighted prior (``DeepKoopman.refit``,
  milliseconds; candidates ``prior_weights``); ``adaptation="retrain"`` warm-starts the
  network itself (``DeepKoopman.retrain``, the paper's retrain; candidates ``rehearsal_s``:
  the new data alone and the new data plus some of the nominal data, which keeps the lifting
  sane where a short excitation does not reach). A candidate counts only if the cascade
  designed on it passes a closed-loop station-keeping simulation on the model itself
  (:func:`validate_in_simulation`: Algorithm 1's "validate the cascade controller in
  simulation"; no other simulator of the changed vessel exists on board); the best of those
  on held-out new data (the last ``holdout_fraction`` of the excitation, not used for
  training) is accepted only if it predicts them better than the old model. The inner and
  outer loop restart when the excitation ends (their state was built on the vessel before the
  change; the outer loop keeps its drift estimate and hold point, since the weather did not
  change: :meth:`~c3d_asv.control.outer.LyapunovOuterLoop.restart`); accepted: the model is
  swapped atomically and the integrator is reset again.
  Measured alternatives (changed tuning problems 1000-1047, objective m + rad 2.151): keeping
  the controller state until the decision and resetting only at a swap gave 2.041 (held out,
  1128-1159: 2.404 -> 2.241) and helps when the refit is rejected (the motor test), but lost on
  18 of 20 unseen seeds of the lake sandbag test (0.49 -> 0.59 m), in the bent-thruster
  test (1.22 -> 1.31 m) and on the launch-changed tuning problems
  (:func:`~c3d_asv.control.tuning.launch_changed_tuning_case`, 1000-1047: 1.279 -> 1.321;
  C3D nominal 1.296); putting the kept integrator back after a rejection: 2.154. Pooled over
  both tuning families 1.715 -> 1.681, within the noise and for one family only: not adopted.
  Accepted or rejected, the detector then relearns: for ``relearn_s`` closed-loop transitions
  are recorded (with ``watch_relearning``, off by default, a provisional detector whose
  reference is the excitation's data watches meanwhile), then a fresh detector is primed with
  the excitation data and those transitions (they describe the vessel as it is now; the old
  reference would keep alarming on the same change), with the nominal data as a prior of total
  weight ``detector_prior_weight`` relative to them (a minute of data alone leaves the
  reference model unsure wherever the vessel later goes) and its own calibrated threshold
  (``residual_h_relearned``), and station keeping goes on with detection.
- Probation (``probation_s``, beyond the paper): a swapped-in model is judged again on the
  transitions recorded in its first ``probation_s`` under its own controller; if it predicts
  them clearly worse than the model before it, that model is put back.

Thresholds. The detector's thresholds are calibrated for a target false-alarm rate on
nominal closed-loop runs of tuning seeds (:func:`calibrated_detector`, cached).

Timing. With ``deterministic=True`` (default; for tests and studies) the retrain result is
collected exactly ``retrain_budget_s`` *simulated* seconds after the retrain started, the
training has no wall-clock limit (only its epoch limits), and the loop joins the thread at
that step if it is still running, so runs are reproducible bit for bit. With
``deterministic=False`` (real time, e.g. on the boat) the thread gets ``retrain_budget_s``
of wall time and the loop polls it each step without blocking.

Every transition is an :class:`~c3d_asv.control.base.Event` with its time: ``detection``
(detail: ``test``, ``statistic``), ``manual_trigger``, ``excitation_start``,
``excitation_end``, ``retrain_start``, ``retrain_done`` (``start_s``, ``end_s``, ``wall_s``,
``accepted``, ``reason``, ``old_error``, ``new_error``, ``candidates``), ``model_swap``
(``version``), ``probation_passed`` / ``probation_failed`` (``version``, ``samples``,
``old_error``, ``new_error``; a failed one is followed by the ``model_swap`` back),
``detector_reset`` (the relearned detector is active again; ``samples``), and the cascade's
``failsafe``/``resume``/``riccati_failed``.

The nominal model (Algorithm 1, lines 1-3) comes from :func:`nominal_model`: random-walk
data of the nominal vessel, a DKR fitted to them, cached on disk under a hash of every
setting that affects it (reproducible by seed).
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import threading
import time
from collections import OrderedDict
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from c3d_asv.control.base import EXCITING, RETRAINING, STATION_KEEPING, Event  # states: beside the contract
from c3d_asv.control.cascade import CascadeController, CascadeParams
from c3d_asv.control.lqr import KoopmanLQRParams, solve_gain
from c3d_asv.control.outer import OuterLoopParams
from c3d_asv.errors import (C3DInputError, DegenerateDataError, ModelFileError, RiccatiError, ScenarioError,
                             SimulationDivergedError)
from c3d_asv.io import source_digest

__all__ = [
    "STATION_KEEPING",
    "EXCITING",
    "RETRAINING",
    "NominalTraining",
    "delay_periods",
    "SupervisorParams",
    "C3DSupervisor",
    "nominal_data",
    "nominal_model",
    "plant_nominal_model",
    "default_cache_dir",
    "training_key",
    "DetectorCalibration",
    "calibrated_detector",
    "delay_candidates",
    "detector_prime_data",
    "validate_in_simulation",
]

_CACHE_FORMAT = "c3d-nominal-1"


# --------------------------------------------------------------------------- nominal model
@dataclass(frozen=True)
class NominalTraining:
    """How the nominal deep Koopman model is obtained (Algorithm 1, lines 1-3).

    Parameters
    ----------
    duration_s : float
        Length of the random-walk data set, s.
    seed : int
        Seed of the excitation and of the simulator's noise.
    dkr : DKRParams or None
        Deep Koopman hyper-parameters. ``None``: the defaults of ``DKRParams`` with
        ``input_map`` below and, if ``delay_from_vessel``, an input-delay shift register of
        ``round(input_delay_s / control_dt)`` past commands, the transport delay of the
        vessel (known a priori, as the paper measured it from a step response: 0.4 s).
        The learned model then predicts the delayed response of a command and the LQR
        plans with it (eq. (3) alone maps ``a_k`` to ``nu_{k+1}``, which a 0.4 s delay makes
        impossible, and the LQR on it oscillates). See :mod:`c3d_asv.koopman.dkr` for both
        extensions. With ``lag_history`` > 0 (below) the register is longer than the delay.
    excitation : RandomWalkParams or None
        Random-walk parameters (``None``: the defaults of ``RandomWalkParams``).
    input_map : str
        ``DKRParams.input_map`` when ``dkr`` is None (``"monotone"``: a learned monotone
        thrust map per thruster, the LQR plans in its output; ``"linear"``: eq. (3)).
    delay_from_vessel : bool
        See ``dkr``.
    lag_history : float
        With ``delay_from_vessel`` (and ``dkr`` None), the shift register also holds the
        commands of the ``ceil(lag_history * thrust_lag_s / control_dt)`` periods before the
        delay, in units of the vessel's thrust-lag time constant (dimensionless, >= 0; 0: the
        delay alone).
        A command's thrust builds up over the lag after the delay, so with the delay alone the
        lifted state misses the commands still acting and the LQR, planning on a faster
        thruster than the real one, drove C3D nominal's surge round a limit cycle (about
        0.17 m/s at 0.4 Hz while holding station, the oracle 0.03 m/s). Measured with C3D
        nominal on tuning problems (nominal, changed and launch-changed; summed objective
        m + rad over the paper's window / the last 60 s; mean command magnitude), registers
        of 4 (the delay alone), 5, 6, 7, 8, 10 and 12 periods (the WAM-V 16: 0.4 s delay,
        0.25 s lag): seeds 1000-1031 4.581 / 4.145 / 0.54, 4.639 / 4.329, 4.519 / 4.131,
        4.542 / 4.007, 4.529 / 4.075 / 0.46, 4.463 / 4.072, 4.540 / 4.103 / 0.46; held out,
        seeds 1032-1095, 4 periods 4.367 / 4.271 / 0.53, 7: 4.445 / 4.212 / 0.44, 8: 4.420 /
        4.236 / 0.45, 10: 4.448 / 4.362 / 0.45: the same accuracy within the noise with 16 %
        less thrust (the command change per period 0.165 -> 0.187). With 1.5 (8 periods) in
        the study (seeds 0-9; summed over the eight tests, m + rad over the paper's window /
        the last 60 s): C3D nominal 6.99 / 7.97 -> 6.55 / 7.17 (``nominal`` 0.91 m / 7.2 deg
        -> 0.86 m / 1.4 deg), C3D 6.68 / 7.83 -> 6.16 / 7.68, mean command magnitude 0.52 ->
        0.41; but detection is slower where a motor weakens, since the smoother commands use
        less thrust for the fault to show in (``motor`` 2.07 -> 5.51 s, ``motor_rudder_load``
        0.73 -> 1.73 s, ``real_motor`` seen on the way in 5 of 10 runs -> none; the bent
        thruster 1.90 -> 1.59 s), C3D on the eleven held-out files was worse, 13.02 -> 14.40 m
        summed (its false alarms 13 -> 7), and the control step 46 -> 50 us (27 lifted
        states). C3D on the changed tuning problems (seeds 1000-1031, detector calibrated in
        the tuning breezes; mean objective over the paper's window / last 60 s, median
        detection delay) 2.065 / 2.099 / 1.05 s with 0, 2.368 / 2.162 / 0.75 s with 0.8 (6
        periods), 2.622 / 2.005 / 0.90 s with 1.5: a refit from 15 s of excitation has twice
        as many command coefficients to estimate.
        Re-measured with 0.4 (5 periods, one command more than the delay; seeds 0-9): in the
        study C3D nominal's ``nominal`` test 0.91 m / 7.2 deg -> 0.86 / 1.3 and C3D 5.87 ->
        5.56 m summed over the eight tests, but 2 false alarms in the 20 unchanged runs (none
        before) and slower detection (``motor_rudder_load`` 0.73 -> 1.43 s, ``real_motor``
        16.0 -> 26.5 s): the thresholds calibrated on the calmer closed loop are higher
        (``nominal`` 10.5 -> 11.1, ``real_nominal`` 12.0 -> 14.0). On the held-out files C3D
        12.58 -> 12.99 m summed over the eleven older ones (false alarms 13 -> 8). In
        ``strong_headwind`` (6 m/s, gusts 1 m/s) C3D nominal's last 60 s 0.78 -> 0.25 m with
        half the thrust (0.54 -> 0.26; the oracle 0.23 m, PID 0.50 m), but not in the same
        wind elsewhere: goals 8 m from the start, wind from ahead or 30 deg off, goal headings
        40, 120, 200, 300 deg, seeds 11-12, last 60 s of 200 s: 0.66-0.87 m -> 0.66-1.30 m,
        although the surge swing falls from 0.19 to 0.03-0.04 m/s (measured at 120 and 300
        deg). After ``late_aft_load``'s 150 kg C3D's last 60 s
        1.24 m / 42 deg -> 0.68 / 11 (the oracle 0.67 / 6), but that load is then seen 19 s
        after it instead of 1.0 s. The limit cycle is what lets the residual test see a
        change while holding station: it is a large free excitation. A probing random walk
        added to every station-keeping command (std 0.1, hold 1 s, with 0.4; tried outside
        the package) did not bring the detection back (``motor`` 2.65 s, ``real_motor``
        34 s with 2 missed). Hence 0 (off) by default; ``[controller.nominal] lag_history =
        0.4`` (or 1.5) in a scenario file turns it on, for steadier thrusters.
    """

    duration_s: float = 600.0
    seed: int = 0
    dkr: Any = None
    excitation: Any = None
    input_map: str = "monotone"
    delay_from_vessel: bool = True
    lag_history: float = 0.0

    def __post_init__(self) -> None:
        v = self.duration_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 < v <= 14400.0):
            raise ScenarioError(f"nominal.duration_s: must be a number in (0, 14400] s, got {v!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ScenarioError(f"nominal.seed: must be an integer >= 0, got {self.seed!r}")
        if self.input_map not in ("monotone", "linear"):
            raise ScenarioError(f"nominal.input_map: must be 'monotone' or 'linear', got {self.input_map!r}")
        if not isinstance(self.delay_from_vessel, bool):
            raise ScenarioError("nominal.delay_from_vessel: must be true or false")
        v = self.lag_history
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v <= 10.0):
            raise ScenarioError(f"nominal.lag_history: must be a number in [0, 10] lag time constants, got {v!r}")

    def resolved(self, *, vessel=None, control_dt: float = 0.1):
        """``(DKRParams, RandomWalkParams)`` with defaults filled in (see ``dkr``)."""
        from c3d_asv.excitation import RandomWalkParams
        from c3d_asv.koopman import DKRParams

        rw = self.excitation if self.excitation is not None else RandomWalkParams()
        if self.dkr is not None:
            return self.dkr, rw
        delay = 0
        if self.delay_from_vessel and vessel is not None:
            lag = float(getattr(vessel, "thrust_lag_s", 0.0) or 0.0)
            delay = delay_periods(vessel=vessel, control_dt=control_dt) \
                + math.ceil(self.lag_history * lag / float(control_dt) - 1e-9)
            from c3d_asv.koopman.base import MAX_INPUT_DELAY_STEPS

            if delay > MAX_INPUT_DELAY_STEPS:
                raise ScenarioError(
                    f"vessel.input_delay_s: the nominal model would carry {delay} past commands (the delay, plus "
                    f"[controller.nominal] lag_history {self.lag_history:g} thrust lags, at a control period of "
                    f"{control_dt:g} s); at most {MAX_INPUT_DELAY_STEPS}: a shorter delay or lag_history, or a longer period")
        return DKRParams(input_map=self.input_map, input_delay_steps=delay), rw


def delay_periods(*, vessel, control_dt: float) -> int:
    """The vessel's transport delay ``input_delay_s`` in whole control periods (rounded; 0 for a
    vessel that states none).

    Examples
    --------
    >>> from c3d_asv.vessel import wamv16
    >>> delay_periods(vessel=wamv16(), control_dt=0.1)   # 0.4 s
    4
    """
    return int(round(float(getattr(vessel, "input_delay_s", 0.0) or 0.0) / float(control_dt)))


def default_cache_dir() -> Path:
    """``$C3D_CACHE_DIR``, else ``$XDG_CACHE_HOME/c3d-asv``, else ``~/.cache/c3d-asv``."""
    env = os.environ.get("C3D_CACHE_DIR")
    if env:
        return Path(env)
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg) if xdg else Path.home() / ".cache"
    return base / "c3d-asv"


def _jsonable(obj: Any) -> Any:
    if hasattr(obj, "__dataclass_fields__"):
        return {k: _jsonable(v) for k, v in asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in sorted(obj.items())}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float):
        return repr(obj)
    if isinstance(obj, (int, str, bool)) or obj is None:
        return obj
    return repr(obj)


def training_key(*, vessel, training: NominalTraining, control_dt: float, physics_dt: float) -> str:
    """Hex digest identifying a nominal model: vessel, data, training settings, periods, code."""
    dkr, rw = training.resolved(vessel=vessel, control_dt=control_dt)
    payload = {"format": _CACHE_FORMAT, "code": source_digest(("vessel", "excitation", "koopman")),
               "vessel": _jsonable(vessel),
               "duration_s": training.duration_s,
               "seed": training.seed, "dkr": _jsonable(dkr), "excitation": _jsonable(rw),
               "control_dt": repr(float(control_dt)), "physics_dt": repr(float(physics_dt))}
    return _digest(payload)


def _digest(payload: dict) -> str:
    """Hex digest of a JSON-able cache payload (its keys sorted)."""
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:20]


def _cache_file(name: str, cache_dir: str | os.PathLike | None) -> Path:
    """``name`` in the cache folder (default :func:`default_cache_dir`)."""
    return Path(cache_dir if cache_dir is not None else default_cache_dir()) / name


def nominal_data(*, vessel, training: NominalTraining, control_dt: float = 0.1, physics_dt: float = 0.01):
    """Random-walk transitions of the nominal vessel (calm water, the paper's sensor noise)."""
    from c3d_asv.excitation import RandomWalk
    from c3d_asv.koopman import collect
    from c3d_asv.vessel import Simulator

    _, rw = training.resolved(vessel=vessel, control_dt=control_dt)
    n = int(round(training.duration_s / control_dt))
    cmds = RandomWalk(rw).generate(n_steps=n, control_dt=control_dt, seed=training.seed)
    sim = Simulator(params=vessel, physics_dt=physics_dt, control_dt=control_dt)
    data = collect(sim, cmds, seed=training.seed)
    if not (np.isfinite(sim.truth.eta).all() and np.isfinite(sim.truth.nu).all()):
        raise SimulationDivergedError(
            "nominal model: the random-walk simulation of the vessel diverged (its true state is not finite): the "
            "physics step cannot integrate this vessel's mass, inertia and damping; try a smaller "
            "[simulation] physics_dt_s")
    return data


def nominal_model(*, vessel, training: NominalTraining = NominalTraining(), control_dt: float = 0.1,
                  physics_dt: float = 0.01, cache_dir: str | os.PathLike | None = None,
                  use_cache: bool = True):
    """The nominal deep Koopman model, trained once and cached.

    Parameters
    ----------
    vessel : VesselParams
        The nominal vessel (before any change).
    training : NominalTraining
        Data and training settings.
    control_dt, physics_dt : float
        Periods of the simulator that produces the data, s.
    cache_dir : path, optional
        Cache folder (default :func:`default_cache_dir`).
    use_cache : bool
        Read and write the cache.

    Returns
    -------
    (DeepKoopman, TransitionSet)
        The model and the data it was trained on.
    """
    dkr_params, _ = training.resolved(vessel=vessel, control_dt=control_dt)
    data = nominal_data(vessel=vessel, training=training, control_dt=control_dt, physics_dt=physics_dt)
    key = training_key(vessel=vessel, training=training, control_dt=control_dt, physics_dt=physics_dt)
    return _cached_fit(dkr_params, data, key=key, path=_cache_file(f"nominal-{key}.dkr", cache_dir),
                       use_cache=use_cache), data


def _cached_fit(dkr_params, data, *, key: str, path: Path, use_cache: bool):
    """The deep Koopman model of ``data`` stored at ``path`` (read without executing code), or
    fitted and stored there (a corrupted entry is fitted again)."""
    from c3d_asv.koopman import DeepKoopman

    if use_cache and path.is_file():
        try:
            return DeepKoopman.load(path)
        except ModelFileError:
            pass  # a corrupted cache entry is rebuilt below
    model = DeepKoopman(dkr_params).fit(data)
    model.meta["nominal_key"] = key
    if use_cache:
        path.parent.mkdir(parents=True, exist_ok=True)
        model.save(path)
    return model


@dataclass(frozen=True)
class _IdentifiedDelay:
    """What :meth:`NominalTraining.resolved` reads of a vessel, for a plant that states no delay."""

    input_delay_s: float
    thrust_lag_s: float = 0.0


def _identified_delay_s(plant) -> float:
    """The input delay of a plant from a step response of both thrusters, s (0 if the fit fails)."""
    from c3d_asv.excitation.step_response import fit_step_response, run_step_test

    try:
        return float(fit_step_response(run_step_test(plant), max_delay_s=2.0).delay_s)
    except (C3DInputError, ArithmeticError, ValueError):
        return 0.0


#: The learning data of plants of the user's own, recorded in this process: ``(caller's key,
#: the plant's class, training, control period) -> (stated or identified delay, data)``.
_PLANT_DATA: OrderedDict[tuple, tuple[Any, Any]] = OrderedDict()
_PLANT_DATA_SIZE = 8


def _record_plant_data(plant, *, training: NominalTraining, control_dt: float):
    """Drive ``plant`` for its learning data: ``(stated or identified delay, TransitionSet)``."""
    from c3d_asv.excitation import RandomWalk
    from c3d_asv.koopman import collect

    if getattr(plant, "input_delay_s", None) is None:
        stated = _IdentifiedDelay(input_delay_s=_identified_delay_s(plant))
    else:
        stated = _IdentifiedDelay(input_delay_s=float(plant.input_delay_s),
                                  thrust_lag_s=float(getattr(plant, "thrust_lag_s", 0.0) or 0.0))
    _, rw = training.resolved(vessel=stated, control_dt=control_dt)
    n = int(round(training.duration_s / control_dt))
    cmds = RandomWalk(rw).generate(n_steps=n, control_dt=control_dt, seed=training.seed)
    return stated, collect(plant, cmds, seed=training.seed)


def _stored_plant_data(plant, *, training: NominalTraining, control_dt: float, cache_dir, use_cache: bool):
    """``(path, (stated delay, data) or None)`` of a plant's learning data on disk, if the plant
    states a ``learning_key`` (see :func:`plant_nominal_model`); None if it states none."""
    key = getattr(plant, "learning_key", None)
    if key is None or not use_cache:
        return None
    if not isinstance(key, str) or not key or len(key) > 200 or not key.isprintable():
        raise ScenarioError(f"vessel.plant: {type(plant).__qualname__}.learning_key must be a non-empty printable "
                            f"string of at most 200 characters, got {key!r}")
    digest = _digest({"format": _CACHE_FORMAT, "code": source_digest(("koopman", "excitation")),
                      "plant": f"{type(plant).__module__}.{type(plant).__qualname__}", "learning_key": key,
                      "training": repr(training), "control_dt": repr(control_dt)})
    path = _cache_file(f"plant-data-{digest}.npz", cache_dir)
    from c3d_asv.koopman import TransitionSet

    try:
        data = TransitionSet.load(path)
        delay = json.loads(path.with_suffix(".json").read_text(encoding="utf-8"))
        stated = _IdentifiedDelay(input_delay_s=float(delay["input_delay_s"]),
                                  thrust_lag_s=float(delay["thrust_lag_s"]))
        if not (math.isfinite(stated.input_delay_s) and math.isfinite(stated.thrust_lag_s)):
            raise ValueError("not finite")
    except (C3DInputError, OSError, ValueError, KeyError, TypeError):
        return path, None   # none yet, or a damaged entry: recorded again
    return path, (stated, data)


def _store_plant_data(path: Path, *, stated, data) -> None:
    """Keep a plant's learning data (and its stated or identified delay) at ``path``."""
    from c3d_asv.io import atomic_write_json

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path.with_suffix(".json"), {"input_delay_s": float(stated.input_delay_s),
                                                  "thrust_lag_s": float(getattr(stated, "thrust_lag_s", 0.0) or 0.0)})
    data.save(path)


def plant_nominal_model(*, plant, training: NominalTraining = NominalTraining(),
                        cache_dir: str | os.PathLike | None = None, use_cache: bool = True,
                        plant_key: str | None = None):
    """The nominal deep Koopman model of a plant the project knows only through the Plant
    contract (``reset``, ``step``, ``control_dt``; no ``base_params``), learnt from its own
    random walk.

    The plant is reset with ``training.seed`` and driven by the random walk of ``training``
    for ``training.duration_s``; a caller that runs it afterwards resets it again. The
    command history of the model covers the plant's ``input_delay_s`` (and ``thrust_lag_s``)
    if it states them; else the delay is identified from a step response of the plant, as the
    paper does (section II.B.1, :func:`~c3d_asv.excitation.step_response.fit_step_response`:
    0.19 s for the example catamaran's 0.2 s, 0.41 s for the WAM-V's 0.4 s, 0.19 s for the
    0.3 s of ``docs/examples/own_boat.py``, whose 0.25 s thrust lag the fit takes in part for a
    pole). The model is cached under a digest of the recorded data, so the same plant gives the
    same model without training again.

    Parameters
    ----------
    plant : Plant
        The nominal vessel, as it is before any change.
    training : NominalTraining
        Data and training settings.
    cache_dir : path, optional
        Cache folder (default :func:`default_cache_dir`).
    use_cache : bool
        Read and write the cache.
    plant_key : str, optional
        A name for this nominal plant that changes whenever what it does could (the study
        passes a digest of the scenario file). With it, the step test and the random walk are
        recorded once per process and reused by later calls with the same key, class,
        ``training`` and control period: a plant written in Python takes seconds to drive for
        the 645 s they last (about 4.5 s for ``docs/examples/own_boat.py``), where one run of the
        study takes 0.4 s. Without it the plant is driven at every call.

    Notes
    -----
    A plant may state ``learning_key``, a string (at most 200 characters) that its author
    changes whenever its dynamics change (e.g. a version and its parameters). Its learning
    data are then also kept on disk, in the cache folder, under that key, its class, ``training``
    and the project's learning code: a plant that wraps a slow simulator or runs in real time
    is driven once, not at every ``c3d run`` (645 s of its time each). Without it nothing is
    stored, since the project cannot see a change to the plant's code.

    Returns
    -------
    (DeepKoopman, TransitionSet, str)
        The model, the data it was trained on, and its key (for the detector's calibration).

    Raises
    ------
    ScenarioError
        The plant gave fewer than 100 finite transitions.
    """
    control_dt = float(plant.control_dt)
    memo = None if plant_key is None else (str(plant_key), type(plant), repr(training), repr(control_dt))
    if memo is not None and memo in _PLANT_DATA:
        _PLANT_DATA.move_to_end(memo)
        stated, data = _PLANT_DATA[memo]
    else:
        stored = _stored_plant_data(plant, training=training, control_dt=control_dt, cache_dir=cache_dir,
                                    use_cache=use_cache)
        if stored is not None and stored[1] is not None:
            stated, data = stored[1]
        else:
            stated, data = _record_plant_data(plant, training=training, control_dt=control_dt)
            if stored is not None and len(data) >= 100:
                _store_plant_data(stored[0], stated=stated, data=data)
        if memo is not None:
            _PLANT_DATA[memo] = (stated, data)
            while len(_PLANT_DATA) > _PLANT_DATA_SIZE:
                _PLANT_DATA.popitem(last=False)
    dkr_params, _ = training.resolved(vessel=stated, control_dt=control_dt)
    if len(data) < 100:
        raise ScenarioError(f"vessel.plant: its random walk of {training.duration_s:g} s gave {len(data)} finite "
                            f"transitions; the nominal model needs at least 100")
    digest = hashlib.sha256()
    for arr in (data.nu, data.a, data.nu_next):
        digest.update(np.ascontiguousarray(arr, dtype=np.float64).tobytes())
    key = _digest({"format": _CACHE_FORMAT, "code": source_digest(("koopman",)), "plant": type(plant).__qualname__,
                   "data": digest.hexdigest(), "dkr": _jsonable(dkr_params), "control_dt": repr(control_dt)})
    model = _cached_fit(dkr_params, data, key=key, path=_cache_file(f"nominal-plant-{key}.dkr", cache_dir),
                        use_cache=use_cache)
    return model, data, key


# --------------------------------------------------------------------------- detector calibration
@dataclass(frozen=True)
class DetectorCalibration:
    """How the change point detector's thresholds are set (Algorithm 1, line 4).

    The detector is primed with the nominal random-walk data (as in every run) and then
    watches closed-loop station keeping of the *nominal* vessel by the nominal cascade, on
    random problems from tuning seeds (>= 1000, never evaluation seeds; see
    :mod:`c3d_asv.control.tuning`); :func:`c3d_asv.detection.calibrate` sets each test's
    threshold for ``false_alarms_per_hour`` and picks the input delay of the residual test.

    Parameters
    ----------
    enabled : bool
        Calibrate (else the detector's defaults, or ``SupervisorParams.detector``, are used).
    false_alarms_per_hour : float
        Target false-alarm rate on nominal operation, 1/h, in (0, 60].
    n_runs : int
        Closed-loop runs monitored.
    run_s : float
        Length of each run, s, in (0, 3600].
    first_seed : int
        First tuning seed.
    max_delay_s : float
        The residual test tries input delays from 0 to this long (rounded up to control
        periods, and at least the vessel's own ``input_delay_s`` plus two periods), s; the
        calibration keeps the one that fits the nominal data best (:func:`delay_candidates`).
        In seconds, so that a faster loop still reaches the vessel's delay: with six periods
        at a 20 Hz loop (0.3 s, short of the WAM-V's 0.4 s) a 40 % motor loss went unseen in
        4 of 4 runs; with the candidates reaching 0.6 s it was seen within 1.15 s (1.13 s at
        10 Hz, where the candidates are the same six periods as before).
    weather : {"tuning", "operating"}
        The weather of the monitored runs. ``"tuning"``: the tuning problems' breezes of
        0-4 m/s from random directions, the same for every vessel. ``"operating"`` (default):
        the environment of the plant the controller is built for
        (:func:`~c3d_asv.control.tuning.calibration_case`: its wind range, gusts, waves and
        current, from random directions), so that weather harsher than the tuning problems is
        not taken for a change of the vessel; a detector calibrated in a gale is, in turn, far
        less sensitive there. Measured (seed 11, nominal WAM-V 16 in a 7 m/s wind, C3D):
        ``"tuning"`` alarmed at 3.5 s on the unchanged vessel, ``"operating"`` not at all
        (threshold 706 against 8.2). In the study's lake tests (gusts 0.5 m/s, chop) it gave
        a nominal threshold of 13.0 against 8.2 and no fewer false alarms after the retrains
        (24 against 19 in 20 runs): those come from the nominal prior of the relearned
        detector describing the trimmed vessel badly, not from the weather. The default since
        the residual test carries a push estimate (seeds 0-9, ``c3d``): on the eleven held-out
        files (``benchmarks/held_out``) 19 -> 8 false alarms in 110 runs (the 6 of a 0.15 m/s
        cross current at 5 s, where the vessel speeds up and the push of the current through
        the quadratic damping grows, the 3 of a gusty 3 m/s wind, the 1 of waves; the 8 left
        are ``long_transit``'s second alarms on arrival, after its one retrain) and
        13.61 -> 13.40 m summed, the cross current's motor loss seen in 10 of 10 runs (4);
        in the study only ``real_motor`` changes (the others' weather is inside the tuning
        problems' or they raise no alarm either way): 0.51 -> 0.43 m, but its motor loss is
        seen during the first transit in 5 of 10 runs instead of 8 (the others 31-34 s late,
        near the goal), a mean delay of 17.5 s against 9.1. A plant without an
        ``environment`` gets the tuning problems, and so does a calm one (the ROS backseat's
        stand-in simulator without ``--scenario``: its calm water is inside their breezes).
    prime_runs : int
        Closed-loop runs of the nominal cascade (on tuning problems after the monitored ones)
        whose transitions join the random-walk data in the residual test's reference (0: the
        random-walk data alone). A random walk need not reach the speeds and turn rates the
        cascade asks for (on a heavy, slow boat its yaw rates stayed below 0.12 rad/s where the
        cascade turns at 0.22), and a reference that extrapolates there raises the thresholds
        of every channel it misfits. The supervisor primes its detector with the same runs
        (:func:`detector_prime_data`). Off by default: measured with 4 runs, the study's lake
        motor change was seen in 9 of 10 runs (seeds 0-9; 1 of 10 without; about 33 s late)
        and on a 1500 kg boat with 400 N motors and a 0.4 s delay a 30 % motor loss in 5 of 5
        (seeds 0-4; 1 of 5 without), but the WAM-V's surge threshold fell from 8.5 to 5.4 and the held-out files
        (``benchmarks/held_out``) drew 12 false alarms before their changes in 20 runs of
        ``port_thruster_bent`` and ``three_changes_late`` (none without): runs of the same
        random problems as the monitored ones make the thresholds fit those problems, not
        other weather and goals. The study's delays went 2.25 / 2.10 / 0.81 s -> 2.44 / 2.17 /
        0.69 s and C3D's summed error 6.69 -> 6.82 m.
    logs : str
        A transition file (``.npz`` or ``.csv``, as ``c3d collect --from-bag`` writes it from a
        bag) of the vessel's own *nominal* operation in its own waters, e.g. a few minutes of
        station keeping recorded before a mission ("": none). The simulated runs describe the
        vessel as its model and weather say; the logs describe it as it is. With logs, each
        channel of the residual test gets the larger of its simulated threshold and the one
        calibrated on the logs for ``false_alarms_per_hour`` (:func:`log_calibrated_detector`:
        every contiguous stretch of at least 90 s is monitored): the logs show what the real
        boat and water add, the simulated runs the manoeuvres a few minutes of logs may not
        hold; the logs can only raise thresholds. The other settings (the tracking
        test, the input delay, the threshold of a detector relearned after a retrain) stay
        those of the simulated calibration, and the logs join the supervisor's detector
        reference. The file's sample period must be the control period. A relative path named
        in a scenario file is taken relative to that file (elsewhere, to the working directory).
    per_channel : bool
        Give each channel of the residual test (surge, sway, yaw rate) the threshold of its own
        nominal behaviour (:func:`c3d_asv.detection.calibrate` with ``per_channel``; the
        target rate is shared among the channels), instead of one threshold set by the channel
        that wanders most (see :mod:`c3d_asv.detection.calibration`, note 4). Measured with
        and without (seeds 0-9): the study's C3D 6.81 -> 6.69 m summed over its eight tests,
        detection 2.36 / 2.15 / 0.88 s -> 2.25 / 2.10 / 0.81 s, the lake motor change seen in
        1 of 10 runs (0 before), no false alarm in the unchanged tests either way; the eleven
        held-out files 17.65 -> 17.35 m summed, 37 -> 41 false alarms in 110 runs (one before
        a change, the others from the detector relearned after a retrain); on a 3 m boat
        not among them a 40 % motor loss seen in 5 of 5 runs (0 before).
    """

    enabled: bool = True
    false_alarms_per_hour: float = 0.1
    n_runs: int = 10
    run_s: float = 150.0
    first_seed: int = 1000
    max_delay_s: float = 0.6
    weather: str = "operating"
    prime_runs: int = 0
    per_channel: bool = True
    logs: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.logs, str):
            raise ScenarioError(f"calibration.logs: must be a file name (a string), got {self.logs!r}")
        for name in ("enabled", "per_channel"):
            if not isinstance(getattr(self, name), bool):
                raise ScenarioError(f"calibration.{name}: must be true or false")
        if self.weather not in ("tuning", "operating"):
            raise ScenarioError(f"calibration.weather: must be 'tuning' or 'operating', got {self.weather!r}")
        # upper bounds: a run of 1e300 s never ended, and a rate of 1e300 per hour failed only
        # after the calibration, naming a threshold derived from it
        for name, hi, unit in (("false_alarms_per_hour", 60.0, "1/h"), ("run_s", 3600.0, "s")):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 < v <= hi):
                raise ScenarioError(f"calibration.{name}: must be a number in (0, {hi:g}] {unit}, got {v!r}")
        v = self.max_delay_s
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v <= 10.0):
            raise ScenarioError(f"calibration.max_delay_s: must be a number in [0, 10] s, got {v!r}")
        for name, lo in (("n_runs", 1), ("first_seed", 1000), ("prime_runs", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ScenarioError(f"calibration.{name}: must be an integer >= {lo}, got {v!r}")


def delay_candidates(calibration: DetectorCalibration, *, vessel=None, control_dt: float = 0.1) -> range:
    """Input delays (control periods) the calibration tries for the residual test.

    ``0 .. max(ceil(max_delay_s / control_dt), round(input_delay_s / control_dt) + 2)``, with
    the vessel's ``input_delay_s`` if it has one (0 otherwise).

    Examples
    --------
    >>> from c3d_asv.vessel import wamv16
    >>> delay_candidates(DetectorCalibration(), vessel=wamv16(), control_dt=0.1)
    range(0, 7)
    >>> delay_candidates(DetectorCalibration(), vessel=wamv16(), control_dt=0.05)
    range(0, 13)
    """
    span = math.ceil(float(calibration.max_delay_s) / float(control_dt) - 1e-9)
    return range(0, max(span, delay_periods(vessel=vessel, control_dt=control_dt) + 2) + 1)


def _detector_fields(params) -> dict[str, Any]:
    """The plain-data fields of DetectorParams (callables excluded)."""
    out = {}
    for f in params.__dataclass_fields__.values():
        if f.name in ("lift", "input_map"):
            continue
        v = getattr(params, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


def calibrated_detector(*, model, nominal_data, base=None, calibration: DetectorCalibration = DetectorCalibration(),
                        outer: OuterLoopParams = OuterLoopParams(), lqr: KoopmanLQRParams = KoopmanLQRParams(),
                        vessel=None, control_dt: float = 0.1, physics_dt: float = 0.01,
                        cache_dir: str | os.PathLike | None = None, cache_key: str | None = None,
                        relearn_prime_s: float | None = None, relearn_prior_weight: float = 0.0,
                        provisional_prime_s: float | None = None, environment=None, plant=None):
    """Detector settings calibrated for a target false-alarm rate on nominal closed-loop runs.

    Parameters
    ----------
    model : DeepKoopman
        The nominal model (its cascade produces the monitored runs).
    nominal_data : TransitionSet
        The nominal random-walk data (primes the residual test).
    base : DetectorParams, optional
        Settings to start from.
    calibration : DetectorCalibration
        Target rate and runs.
    outer, lqr : OuterLoopParams, KoopmanLQRParams
        The cascade used in the runs.
    vessel : VesselParams, optional
        Nominal vessel (default WAM-V 16).
    control_dt, physics_dt : float
        Simulator periods, s.
    cache_dir : path, optional
        Cache folder; with ``cache_key``, the result is stored there as JSON.
    cache_key : str, optional
        Key of the nominal model (see :func:`training_key`).
    relearn_prime_s : float, optional
        Also set ``residual_h_relearned``: the threshold of a detector relearned after a
        retrain from ``relearn_prime_s`` seconds of data with the nominal data as a prior of
        weight ``relearn_prior_weight`` (as :class:`C3DSupervisor` does), for the same
        false-alarm rate. It is measured where such a detector works: on runs of *changed*
        vessels (the changes of :func:`~c3d_asv.control.tuning.changed_tuning_case` of the
        calibration seeds), whose first ``relearn_prime_s`` seconds are that short record; the
        rest is monitored, and the block maxima give the threshold as in
        :func:`c3d_asv.detection.calibrate` (never below ``residual_h``). Measured (seeds
        0-9): calibrated on the nominal vessel relearned, the threshold was 23.6 and the
        relearned detectors raised 8 + 8 false alarms in the study's lake trim tests (10 runs
        each, about 24 per hour of monitoring against a target of 0.1) and 2 on the held-out
        900 kg catamaran; on changed vessels it is 146 and they raised none, while a second
        change of the held-out ``second_change`` (port motor at 30 %, 130 s) is seen in 3 of
        10 runs (9 of 10 before), which with one retrain per run (``max_retrains``) is only
        logged anyway.
    relearn_prior_weight : float
        See ``relearn_prime_s``.
    provisional_prime_s : float, optional
        With ``relearn_prime_s``, also set ``residual_h_provisional``: the threshold of the
        provisional detector that watches the minute after a retrain, primed from the first
        ``provisional_prime_s`` seconds (the excitation's length) in the same way.
    environment : Environment, optional
        The operating environment: the monitored problems are
        :func:`~c3d_asv.control.tuning.calibration_case` in it (its wind range, gusts, waves and
        current), so that weather alone does not raise alarms. ``None``: the tuning problems'
        breezes of 0-4 m/s.
    plant : Plant, optional
        A plant known only through the Plant contract (:func:`plant_nominal_model`): the runs
        are made on it, in its own weather (``vessel``, ``physics_dt`` and ``environment`` do
        not apply), and since it cannot be changed the relearned thresholds are measured on
        its nominal runs relearned (lower than on changed vessels: more false alarms after a
        retrain).

    Returns
    -------
    DetectorParams
    """
    from c3d_asv.control.tuning import calibration_case
    from c3d_asv.detection import DetectorParams, NominalStream, calibrate
    from c3d_asv.io import atomic_write_text
    from c3d_asv.vessel import Simulator, wamv16

    base = base if base is not None else DetectorParams()
    vessel = vessel if vessel is not None else wamv16()
    seeds = range(calibration.first_seed, calibration.first_seed + calibration.n_runs)
    path = None
    if cache_key is not None:
        payload = {"format": _CACHE_FORMAT, "model": cache_key, "base": _jsonable(_detector_fields(base)),
                   "code": source_digest(("control", "detection")),
                   # the logs (log_calibrated_detector) act after this cache
                   "calibration": _jsonable(replace(calibration, logs="")), "outer": _jsonable(outer), "lqr": _jsonable(lqr),
                   "relearn": [relearn_prime_s, relearn_prior_weight, provisional_prime_s],
                   "vessel": _jsonable(vessel), "control_dt": repr(control_dt), "physics_dt": repr(physics_dt),
                   "plant": None if plant is None else type(plant).__qualname__,
                   # the monitored problems themselves, so the cache follows any change of them
                   "cases": [repr(calibration_case(seed, environment=environment)) for seed in seeds]}
        path = _cache_file(f"detector-{_digest(payload)}.json", cache_dir)
        if path.is_file():
            try:
                fields_ = json.loads(path.read_text())
                fields_ = {k: (tuple(v) if isinstance(v, list) else v) for k, v in fields_.items()}
                return DetectorParams(**fields_, lift=base.lift, input_map=base.input_map)
            except (ValueError, TypeError, C3DInputError):
                pass  # unreadable cache entry: recompute
    runs = dict(model=model, outer=outer, lqr=lqr, vessel=vessel, control_dt=control_dt, physics_dt=physics_dt,
                environment=environment, run_s=calibration.run_s, plant=plant)
    monitored = [NominalStream(nu, a, err, dt=control_dt) for nu, a, err in _closed_loop_runs(seeds=seeds, **runs)]
    closed = detector_prime_data(model=model, calibration=calibration, outer=outer, lqr=lqr, vessel=vessel,
                                 control_dt=control_dt, physics_dt=physics_dt, cache_dir=cache_dir,
                                 cache_key=cache_key, environment=environment, plant=plant)
    prime = [NominalStream(nu, a, None, dt=control_dt) for nu, a in _streams(nominal_data)]
    if closed is not None:
        prime += [NominalStream(nu, a, None, dt=control_dt) for nu, a in _streams(closed)]
    params = calibrate(prime + monitored, calibration.false_alarms_per_hour, base=base,
                       prime_fraction=len(prime) / (len(prime) + len(monitored)),
                       delay_candidates=delay_candidates(calibration, vessel=vessel, control_dt=control_dt),
                       per_channel=calibration.per_channel)
    if relearn_prime_s is not None:
        # a relearned detector describes a *changed* vessel (with the nominal data as its prior):
        # its threshold comes from runs of changed vessels, relearned the same way
        changed = monitored if plant is not None else [
            NominalStream(nu, a, err, dt=control_dt) for nu, a, err in _closed_loop_runs(seeds=seeds, changed=True, **runs)]
        params = replace(params, residual_h_relearned=_relearned_threshold(
            params, nominal_data, changed, prime_s=float(relearn_prime_s), prior_weight=float(relearn_prior_weight),
            target_per_hour=calibration.false_alarms_per_hour))
        if provisional_prime_s is not None:
            params = replace(params, residual_h_provisional=_relearned_threshold(
                params, nominal_data, changed, prime_s=float(provisional_prime_s),
                prior_weight=float(relearn_prior_weight), target_per_hour=calibration.false_alarms_per_hour))
    if path is not None:
        # thresholds can be inf (a test that never produced a statistic): JSON's Infinity
        atomic_write_text(path, json.dumps(_jsonable_plain(_detector_fields(params)), indent=2, allow_nan=True))
    return params


def _closed_loop_runs(*, model, seeds, outer, lqr, vessel, control_dt: float, physics_dt: float, environment,
                      run_s: float, changed: bool = False, plant=None) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Closed-loop runs of the nominal cascade on the calibration problems of ``seeds``:
    ``(nu (T+1, 3), a (T, 2), tracking error (T,))`` each. With ``changed``, the vessel changes
    as in :func:`~c3d_asv.control.tuning.changed_tuning_case` of the seed (from t = 2 s). With
    ``plant`` (a plant known only through the Plant contract) the runs are made on it, in its
    own weather, and ``changed`` is not possible."""
    from c3d_asv.control.tuning import calibration_case, changed_tuning_case
    from c3d_asv.vessel import Simulator

    fast = model.to_fast()
    n = int(round(run_s / control_dt))
    out = []
    for seed in seeds:
        case = calibration_case(seed, environment=environment)
        if plant is not None:
            sim = plant
        else:
            changes = changed_tuning_case(seed).changes if changed else ()
            sim = Simulator(params=vessel, physics_dt=physics_dt, control_dt=control_dt,
                            environment=case.environment, changes=changes)
        ctl = CascadeController(model=fast, outer=outer, lqr=lqr)
        obs = sim.reset(seed=case.seed, initial_pose=case.initial_pose)
        ctl.reset(goal=case.goal)
        nus, acts, errs = [np.asarray(obs.nu, dtype=float).copy()], [], []
        for _ in range(n):
            a = ctl.command(obs)
            acts.append(a)
            errs.append(float(ctl.status()["tracking_error"]))
            obs = sim.step(a)
            nus.append(np.asarray(obs.nu, dtype=float).copy())
        out.append((np.array(nus), np.array(acts), np.array(errs)))
    return out


#: Shortest contiguous stretch of logs that :func:`log_calibrated_detector` monitors, s: one
#: block of the block maxima (60 s) after the residual test's warm-up.
MIN_LOG_STRETCH_S = 90.0


def log_calibrated_detector(params, *, logs, nominal_data, calibration: DetectorCalibration = DetectorCalibration(),
                            vessel=None, control_dt: float = 0.1):
    """``params`` with the residual test's thresholds calibrated on logs of nominal operation.

    Parameters
    ----------
    params : DetectorParams
        The detector of the simulated calibration (:func:`calibrated_detector`); its other
        settings are kept.
    logs : path or TransitionSet
        Transitions of the vessel's nominal operation (``DetectorCalibration.logs``).
    nominal_data : TransitionSet
        The nominal random-walk data, which primes the reference as in every run.
    calibration : DetectorCalibration
        Target rate, per-channel thresholds, input delays tried.
    vessel : VesselParams, optional
        For the input delays tried (:func:`delay_candidates`).
    control_dt : float
        Control period, s; the logs' sample period must equal it.

    Returns
    -------
    params : DetectorParams
        ``params`` with ``residual_h`` and ``residual_weights`` such that every channel's
        threshold is the larger of ``params``'s and the one calibrated on the logs.
    data : TransitionSet
        The logs (the supervisor adds them to its detector's reference).

    Raises
    ------
    ScenarioError
        One line naming ``calibration.logs``: the file does not load (or is not a transition
        file of (u, v, r) and two thruster commands), its sample period is not the control
        period, or no contiguous stretch lasts :data:`MIN_LOG_STRETCH_S` seconds.

    Notes
    -----
    The residual test's reference is primed with the nominal data alone, and every contiguous
    stretch of the logs of at least :data:`MIN_LOG_STRETCH_S` is monitored with the reference
    still learning (shorter ones are skipped); :func:`c3d_asv.detection.calibrate` sets the
    thresholds for ``calibration.false_alarms_per_hour`` from the block maxima (per channel with
    ``calibration.per_channel``); each channel keeps the larger of that and its simulated
    threshold. The supervisor's detector then has the logs in its reference as well, which
    makes its statistics smaller on such operation than the ones calibrated on: the thresholds
    err on the side of fewer false alarms.
    """
    from c3d_asv.detection import NominalStream, calibrate
    from c3d_asv.koopman import TransitionSet

    where = "calibration.logs"
    if isinstance(logs, TransitionSet):
        data, name = logs, "the logs"
    else:
        name = str(logs)
        try:
            data = TransitionSet.load(logs)
        except C3DInputError as exc:
            raise ScenarioError(f"{where}: {exc}") from None
    dt = float(data.dt) if len(data) >= 2 else math.nan
    if not math.isclose(dt, float(control_dt), rel_tol=1e-3):
        raise ScenarioError(f"{where}: {name}: sample period {dt:g} s is not the control period "
                            f"{float(control_dt):g} s")
    shortest = int(math.ceil(MIN_LOG_STRETCH_S / float(control_dt) - 1e-9))
    monitored = [NominalStream(nu, a, None, dt=control_dt) for nu, a in _streams(data) if a.shape[0] >= shortest]
    if not monitored:
        raise ScenarioError(f"{where}: {name}: no contiguous stretch of at least {MIN_LOG_STRETCH_S:g} s "
                            f"({shortest} samples) to calibrate on")
    nominal = [NominalStream(nu, a, None, dt=control_dt) for nu, a in _streams(nominal_data)]
    fitted = calibrate(monitored, calibration.false_alarms_per_hour, base=params, prime_streams=nominal,
                       delay_candidates=delay_candidates(calibration, vessel=vessel, control_dt=control_dt),
                       per_channel=calibration.per_channel)
    h, weights = _larger_thresholds(params, fitted)
    return replace(params, residual_h=h, residual_weights=weights), data


def _larger_thresholds(a, b) -> tuple[float, tuple[float, ...] | None]:
    """The residual test's ``(residual_h, residual_weights)`` whose threshold of every channel
    (``residual_h / w_i``) is the larger of ``a``'s and ``b``'s; a channel without a finite
    threshold on one side (no statistic there) takes the other's; ``a``'s own when no channel
    has a finite one."""
    wa, wb = a.residual_weights, b.residual_weights
    n = len(wa) if wa is not None else (len(wb) if wb is not None else 1)

    def per_channel(p) -> list[float]:
        w = p.residual_weights if p.residual_weights is not None else (1.0,) * n
        return [p.residual_h / wi if wi > 0 else math.inf for wi in w]

    hs = []
    for x, y in zip(per_channel(a), per_channel(b)):
        finite = [v for v in (x, y) if math.isfinite(v)]
        hs.append(max(finite) if finite else math.inf)
    if not all(math.isfinite(v) and v > 0 for v in hs):
        return a.residual_h, wa
    h = max(hs)
    if wa is None and wb is None:
        return h, None
    return h, tuple(h / v for v in hs)


def detector_prime_data(*, model, calibration: DetectorCalibration = DetectorCalibration(),
                        outer: OuterLoopParams = OuterLoopParams(), lqr: KoopmanLQRParams = KoopmanLQRParams(),
                        vessel=None, control_dt: float = 0.1, physics_dt: float = 0.01,
                        cache_dir: str | os.PathLike | None = None, cache_key: str | None = None,
                        environment=None, plant=None):
    """Closed-loop transitions that join the random-walk data in the detector's reference.

    ``calibration.prime_runs`` runs of the nominal cascade on the calibration problems that
    follow the monitored ones (seeds ``first_seed + n_runs`` on), as a
    :class:`~c3d_asv.koopman.TransitionSet` with one episode per run; ``None`` when
    ``prime_runs`` is 0. With ``cache_key`` the set is cached (``.npz``, read without
    executing code). Parameters as :func:`calibrated_detector`.
    """
    from c3d_asv.control.tuning import calibration_case
    from c3d_asv.koopman import TransitionSet
    from c3d_asv.vessel import wamv16

    if calibration.prime_runs == 0:
        return None
    vessel = vessel if vessel is not None else wamv16()
    first = calibration.first_seed + calibration.n_runs
    seeds = range(first, first + calibration.prime_runs)
    path = None
    if cache_key is not None:
        payload = {"format": _CACHE_FORMAT, "model": cache_key, "code": source_digest(("control",)),
                   "outer": _jsonable(outer), "lqr": _jsonable(lqr), "run_s": repr(calibration.run_s),
                   "vessel": _jsonable(vessel), "control_dt": repr(control_dt), "physics_dt": repr(physics_dt),
                   "plant": None if plant is None else type(plant).__qualname__,
                   "cases": [repr(calibration_case(seed, environment=environment)) for seed in seeds]}
        path = _cache_file(f"detector-prime-{_digest(payload)}.npz", cache_dir)
        if path.is_file():
            try:
                return TransitionSet.load(path)
            except C3DInputError:
                pass  # unreadable cache entry: recompute
    runs = _closed_loop_runs(model=model, seeds=seeds, outer=outer, lqr=lqr, vessel=vessel, control_dt=control_dt,
                             physics_dt=physics_dt, environment=environment, run_s=calibration.run_s, plant=plant)
    data = TransitionSet.concat([TransitionSet.from_trajectory(t=np.arange(a.shape[0] + 1) * control_dt, nu=nu, a=a,
                                                               episode=i) for i, (nu, a, _) in enumerate(runs)])
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        data.save(path)
    return data


def _interpolated(t0: float, nu0: np.ndarray, t1: float, nu1: np.ndarray, t: float) -> np.ndarray:
    """The velocity at ``t`` on the straight line between ``(t0, nu0)`` and ``(t1, nu1)``
    (``nu1`` if ``t1 <= t0``)."""
    return nu0 + ((t - t0) / (t1 - t0)) * (nu1 - nu0) if t1 > t0 else nu1


def _one_threshold(params, h: float):
    """``params`` with one residual threshold ``h`` for every channel (no channel weights): what a
    relearned detector uses, since the weights describe the nominal reference's channels."""
    return replace(params, residual_h=h, residual_weights=None)


def _relearned_threshold(params, nominal_data, monitored, *, prime_s: float, prior_weight: float,
                         target_per_hour: float) -> float:
    """Residual threshold of a relearned detector (see :func:`calibrated_detector`)."""
    from c3d_asv.detection import ResidualChangeDetector
    from c3d_asv.detection.calibration import threshold_for_rate

    if "residual" not in params.tests or not monitored:
        return params.residual_h
    free = ResidualChangeDetector(replace(_one_threshold(params, math.inf), tests=("residual",)))
    use_prior = prior_weight > 0.0 and nominal_data is not None and len(nominal_data) > 0
    if use_prior:
        free.prime(_streams(nominal_data))  # once; each run starts from a copy
    series = []
    for st in monitored:
        k = int(round(prime_s / st.dt))
        if st.n_steps <= k + 1:
            continue
        det = free.copy()
        try:
            if use_prior:
                det.discount_reference(weight=min(1.0, prior_weight * k / len(nominal_data)))
            det.prime([(st.nu[:k + 1], st.a[:k])])
        except (C3DInputError, ArithmeticError):
            continue
        vals = np.full(st.n_steps - k, np.nan)
        for j in range(k, st.n_steps):
            det.update(st.nu[j], st.a[j], st.nu[j + 1])
            if det.warmed_up:
                vals[j - k] = det.statistic
        series.append(vals)
    if not series:
        return params.residual_h
    thr, _, _, n_maxima, _, _ = threshold_for_rate(series, dt=monitored[0].dt, target_per_hour=target_per_hour)
    return params.residual_h if n_maxima == 0 else float(max(thr, params.residual_h))


def _jsonable_plain(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (float(v) if isinstance(v, (np.floating,)) else int(v) if isinstance(v, np.integer) else v)
            for k, v in d.items()}


# --------------------------------------------------------------------------- supervisor
@dataclass(frozen=True)
class SupervisorParams:
    """Settings of Algorithm 1's supervisor.

    Parameters
    ----------
    excitation_s : float
        Duration of the random-walk excitation after an alarm, s. Measured (C3D, seeds
        1000-1047, objective m + rad over the paper's window, changed / launch-changed tuning
        problems): 8 s 2.319 / 1.310, 15 s 2.151 / 1.279, 25 s 2.459 / 1.263.
    excitation : RandomWalkParams or None
        Random-walk parameters (``None``: the defaults of ``RandomWalkParams``, with
        ``std = dither_std`` in the dither mode).
    dither_std : float
        Standard deviation of the random walk added to the station-keeping command in the
        dither mode when ``excitation`` is None. The closed-form refit with the nominal prior
        needs no more excitation than closed-loop operation gives, and every dither throws
        the vessel off its course: on changed tuning problems (seeds 1000-1047, 48 problems,
        objective as below, with the approach along the goal line) 0.1 gave 2.476, 0.03
        gave 2.248 and 0.01 gave 2.204 (C3D nominal 2.186).
    excitation_seed : int
        Seed of the first excitation (the n-th uses ``excitation_seed + n``).
    retrain_budget_s : float
        Deterministic mode: simulated seconds after which the retrain result is collected;
        real-time mode: wall-clock limit of the training, s.
    deterministic : bool
        See the module notes.
    holdout_fraction : float
        Tail of the excitation data held out for the acceptance test, in (0, 0.5].
    accept_horizon : int
        Prediction horizon of the acceptance test, control periods.
    accept_margin : float
        The new model must have ``new_error < (1 - accept_margin) * old_error``.
    max_retrains : int
        Alarms after this many retrains are logged but ignored (1, as in each of the paper's
        tests: one change, one retrain; raise it for long missions with several changes).
    retrain_window_s : float
        Only the retrains started within the last ``retrain_window_s`` seconds count toward
        ``max_retrains``, s (``inf``, default: every retrain of the run). A finite window
        refills the budget: a false alarm early in a long mission does not leave a later
        change without a retrain, while alarms that follow each other still cannot make the
        vessel excite and retrain more than ``max_retrains`` times per window. Measured with
        120 s (seeds 0-9): the study's goal rows went from 4 to 3 passing, and on the held-out
        ``long_transit`` (a false alarm in the first turn, the motor change at 40 s absorbed by
        the detector relearned meanwhile) C3D's mean distance error rose from 1.14 to 1.38 m:
        the second retrains came on arrival and moved the scoring window later. Hence off.
    relearn_s : float
        After a retrain ends, the supervisor records closed-loop transitions for this long; then
        a fresh detector is primed with the excitation data and these transitions (60 s of
        random walk alone are too few for its reference model), s.
    watch_relearning : bool
        During ``relearn_s`` a provisional detector watches the vessel, its reference the
        excitation's data with the nominal data as a prior and its own calibrated threshold
        (``DetectorParams.residual_h_provisional``; none watches if the calibration did not
        set it). Off by default: the detector is then off during that minute, and a change in
        it (a second damage soon after the first) is never seen, since the fresh detector takes
        it for the vessel's normal behaviour. Measured with it on, seeds 0-3, on two files of
        the WAM-V (a thruster bent at 74 s, a dead motor at 95 s, 3.5 s after the swap, with or
        without a load at 90 s): the dead motor seen 3.2-6.3 s after it in 8 of 8 runs (never
        without). But 15 s of data are a narrow reference, and it alarms wherever the vessel
        leaves them: with one retrain per run (the alarms only logged) the study's false alarms
        went 0 -> 1 in 80 ``c3d`` runs (``motor_rudder``) and the held-out files' 2 -> 6 in 150
        (4 in ``dead_motor_wind``, a vessel that drifts off after its motor dies); with
        ``max_retrains = 3`` on the two files, it set off a third retrain 6-13 s after the
        second in 3 of 8 runs, and relearning the dead motor did not pay (``c3d`` over the
        paper's window 2.79 -> 3.19 m and 2.80 -> 3.17 m; the last 60 s 4.56 -> 3.96 m and
        3.62 -> 5.07 m; C3D nominal 1.70 and 1.73 m). Turn it on (with a larger
        ``max_retrains``) where seeing a second damage matters more than those alarms.
    rehearsal_s : tuple of float
        Retrain candidates, tried in turn in the background: each warm-starts from the current
        model on the new excitation data plus the first ``rehearsal_s`` seconds of the nominal
        data (0: the new data alone, the paper's retrain). The best candidate on the held-out
        new data among those that pass the validation is the one considered for acceptance.
        Rehearsing some old data keeps the lifting well-behaved where 45 s of new data do not
        reach (a retrain on the new data alone often yields a lifted model that is unstable
        in closed loop); the acceptance test on new data only still decides.
    adaptation : {"refit", "retrain", "both"}
        How the candidates are made. ``"retrain"``: the paper's warm-start training of the
        network on the new data (candidates ``rehearsal_s``). ``"refit"`` (default, beyond the
        paper): the lifting and the input map are kept and only ``A, B, d`` are recomputed
        in closed form (eq. (12) as weighted least squares, :meth:`DeepKoopman.refit`) on the
        new data plus the nominal data with total weight ``prior_weights``; a change of
        thrusters or of mass keeps the velocity dynamics linear in the same lifted features,
        so this is the part of the model that changes, and it is determined by far fewer
        samples than the network. ``"both"``: all candidates of both kinds.
    prior_weights : tuple of float
        Refit candidates: the nominal data's total weight relative to the new data's.
    detector_prior_weight : float
        Weight of the nominal data, relative to the new data, in the reference of the
        detector relearned after a retrain (0: the new data alone). Its threshold is
        ``residual_h_relearned`` of the detector settings when the calibration set it
        (:func:`calibrated_detector` with ``relearn_prime_s``, which the factory passes),
        else ``residual_h``. On nominal closed-loop runs, a reference relearned from 75 s
        needs a threshold of about 49000 alone, 22 with weight 0.3, 9 with 1.0 (nominal
        threshold 8.2, seeds 1000-1019). On changed tuning problems (seeds 1000-1047, 48 runs
        of 150 s, about 56 min monitored after the retrains) with the calibrated thresholds:
        1 false alarm with 0.1 (threshold 69), 7 with 0.3 (24), 19 with 1.0 (13), against 21
        with 0.3 and the nominal threshold: a heavier prior keeps more of the old vessel in the
        reference, a lighter one needs a threshold that only a large second change reaches.
        (Those thresholds were calibrated on the nominal vessel relearned; calibrated on
        changed vessels, as now, weight 0.3 gives 146 and no false alarm in the study; see
        :func:`calibrated_detector`.)

    Measured (C3D on changed-vessel tuning problems, :func:`~c3d_asv.control.tuning.changed_tuning_case`,
    objective mean distance m + mean heading rad over the paper's window, before the
    approach along the goal line of the outer loop existed): seeds 1100-1111, the former
    defaults (``adaptation="retrain"``, 60 s of dither with std 0.55, 10 s budget) 4.98, with
    3 problems never back within 2 m after the swap; ``"refit"``, 15 s, std 0.25: 3.07;
    std 0.1: 3.70; ``"both"``: 3.12 (C3D nominal: 2.61). Seeds 1112-1135: ``"refit"``, 15 s,
    std 0.1: 2.31, std 0.25: 2.48 (C3D nominal 2.15). A model of the changed vessel refitted
    offline from 60 s of random walk and handed to the cascade from the start gave 2.27
    against 2.15 with the nominal model on the same problems: on these changes the LQR's
    integrator absorbs the model error and the outer loop, not the model, limits the
    accuracy; a short, gentle excitation costs the least.
    validate : bool
        Run :func:`validate_in_simulation` on a new model before accepting it (Algorithm 1,
        "validate the cascade controller in simulation"); without it only the Riccati
        equation is checked.
    excitation_mode : {"random_walk", "dither"}
        ``"random_walk"``: the random walk alone drives the thrusters (the paper); the vessel
        drifts away meanwhile. ``"dither"``: the random walk is added to the station-keeping
        command (clipped to [-1, 1]), so the vessel stays near the goal; the data are then
        closed-loop data. Default ``"dither"`` (beyond the paper, whose future work asks for
        data collection more efficient than the plain random walk): on changed-vessel tuning
        problems (seeds 2100-2107, :func:`~c3d_asv.control.tuning.changed_tuning_case`) it
        gave a mean distance error of 1.73 m and VRX score 3.40 against 2.70 m and 12.83 with
        the plain random walk.
    bumpless_transfer : bool
        Restart the inner loop at the excitation's end and at a model swap from the command
        last sent (:meth:`~c3d_asv.control.cascade.CascadeController.restart_inner`), instead of
        from a zero integrator (Algorithm 1's reset). Without it the first command after the
        restart is the state feedback alone, which brakes a vessel under way: measured on the
        built-in changed tests at seeds 1000-1004 (15 runs), the command jumped by 1.35 (median;
        at most 1.75 of the range 2) at the excitation's end and the surge speed fell by
        0.36 m/s within 1.5 s; at a swap the jump was 1.60. With it both jumps are 0 and the
        speed falls by 0.01 m/s. Accuracy on changed tuning problems (seeds 1000-1047, objective
        m + rad over the paper's window) was equal within the noise: 1.643 / 40.3 deg -> 1.678 /
        41.5 deg (changed, paired difference +0.057 +- 0.064), 0.936 / 19.7 -> 0.940 / 19.8
        (launch-changed, +0.006 +- 0.037); in the study (seeds 0-9) C3D's summed error rose from
        6.69 to 6.96 m (``motor`` 1.09 -> 0.97 m, ``motor_rudder`` 1.20 -> 1.29,
        ``motor_rudder_load`` 1.18 -> 1.28, ``real_motor_trim_sandbag`` 0.38 -> 0.52): the braking
        restart makes a slower arrival, which the paper's score window rewards. (At the swap
        alone, measured in an earlier version: changed tuning problems 1.871 -> 2.020, seeds
        1100-1131, launch-changed 1.646 -> 1.677, seeds 1000-1031.) Off by default; turn it on
        where thruster jolts matter more than that.
    probation_s : float
        After a model swap the new model is on probation for this long, s (0: off; beyond the
        paper). The acceptance test and the validation in simulation judge a candidate on the
        excitation's data and on the candidate itself; neither sees a controller that the
        model's errors make go wrong on the real vessel, whose closed loop then leaves the
        region the excitation covered (measured: a thruster bent by -22 deg in a 3 m/s wind,
        where a refit that predicted the held-out data twice as well as the old model gave an
        LQR that spun the vessel round for the rest of the run). At the end of the probation
        (or of the relearning, if that is shorter) both models predict the transitions
        recorded since the swap (the acceptance test's error, horizon ``accept_horizon``); if
        the new model's error is above ``1 + probation_margin`` times the old one's, the old
        model is put back (events ``probation_failed`` and ``model_swap``; the inner loop
        restarts as at a swap), else ``probation_passed``. Either way the detector relearns
        from the data of the changed vessel. The decision takes about 4 ms, once, inside that
        control step.
    probation_margin : float
        See ``probation_s`` (>= 0; 20 s of closed-loop data give a noisy error).
    probation_progress_min : float
        The probation also judges the closed loop the new model gives (beyond the paper): if
        the outer loop was in the far mode for at least 90 % of the probation and asked for a
        real approach (the sum of its surge demands' magnitudes times the control period, at
        least a quarter of ``u_max`` times ``probation_s``: the far mode asks astern when the
        goal lies astern, which also closes the distance), the vessel must have closed its measured
        distance to the goal by at least this fraction of that sum, else the old model is put
        back (``probation_failed`` with ``made_m`` and ``asked_m``); dimensionless, in [0, 1]
        (0: off). A prediction error over closed-loop data can miss an LQR that the new
        model's input map makes swing the thrusters from stop to stop: the vessel then turns
        about its course and makes little way. Measured on random vessels
        (``benchmarks/sweep.py`` files 60-89, seeds 0-1, the 28 probations judged there): a
        tracking closed loop makes 0.73-1.15 of the way asked (a bent thruster, a beam wind),
        while the three refits that never brought their 41-44 kg boats within 2 m of a goal
        80-115 m away (C3D nominal reached all three) made -0.08, 0.33 and 0.57 of it, their
        commands at a stop 86-99 % of the time. 0.5 ("at least half the way asked") puts
        back the first two; the closest tracking loop keeps a margin of 0.23.
    detector : DetectorParams or None
        Change point detector settings (``None``: defaults).
    """

    excitation_s: float = 15.0
    excitation: Any = None
    dither_std: float = 0.01
    detector_prior_weight: float = 0.3
    excitation_seed: int = 0
    retrain_budget_s: float = 2.0
    deterministic: bool = True
    holdout_fraction: float = 0.25
    accept_horizon: int = 20
    accept_margin: float = 0.05
    max_retrains: int = 1
    retrain_window_s: float = math.inf
    relearn_s: float = 60.0
    watch_relearning: bool = False
    rehearsal_s: tuple[float, ...] = (150.0, 300.0, 0.0)
    adaptation: str = "refit"
    prior_weights: tuple[float, ...] = (0.1, 0.3, 1.0)
    validate: bool = True
    excitation_mode: str = "dither"
    bumpless_transfer: bool = False
    probation_s: float = 20.0
    probation_margin: float = 0.5
    probation_progress_min: float = 0.5
    detector: Any = None

    def __post_init__(self) -> None:
        for name in ("excitation_s", "retrain_budget_s", "relearn_s", "accept_margin", "holdout_fraction",
                     "dither_std", "detector_prior_weight", "probation_s", "probation_margin"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ScenarioError(f"supervisor.{name}: must be a finite number >= 0, got {v!r}")
        w = self.retrain_window_s
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not w > 0:
            raise ScenarioError(f"supervisor.retrain_window_s: must be a number > 0 (inf: the whole run), got {w!r}")
        if self.excitation_s <= 0 or self.retrain_budget_s <= 0:
            raise ScenarioError("supervisor.excitation_s and supervisor.retrain_budget_s: must be > 0")
        if not (0.0 < self.holdout_fraction <= 0.5):
            raise ScenarioError(f"supervisor.holdout_fraction: must be in (0, 0.5], got {self.holdout_fraction!r}")
        v = self.probation_progress_min
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0.0 <= v <= 1.0):
            raise ScenarioError(f"supervisor.probation_progress_min: must be a number in [0, 1], got {v!r}")
        if self.accept_margin >= 1.0:
            raise ScenarioError(f"supervisor.accept_margin: must be < 1, got {self.accept_margin!r}")
        for name in ("accept_horizon", "max_retrains", "excitation_seed"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < (1 if name == "accept_horizon" else 0):
                raise ScenarioError(f"supervisor.{name}: must be a non-negative integer, got {v!r}")
        reh = self.rehearsal_s
        if (not isinstance(reh, tuple) or not reh or any(isinstance(v, bool) or not isinstance(v, (int, float))
                                                          or not (0.0 <= v < math.inf) for v in reh)):
            raise ScenarioError(f"supervisor.rehearsal_s: must be a non-empty tuple of seconds >= 0, got {reh!r}")
        pw = self.prior_weights
        if (not isinstance(pw, tuple) or not pw or any(isinstance(v, bool) or not isinstance(v, (int, float))
                                                        or not (0.0 <= v < math.inf) for v in pw)):
            raise ScenarioError(f"supervisor.prior_weights: must be a non-empty tuple of numbers >= 0, got {pw!r}")
        if self.adaptation not in ("refit", "retrain", "both"):
            raise ScenarioError(f"supervisor.adaptation: must be 'refit', 'retrain' or 'both', got {self.adaptation!r}")
        for name in ("deterministic", "validate", "bumpless_transfer", "watch_relearning"):
            if not isinstance(getattr(self, name), bool):
                raise ScenarioError(f"supervisor.{name}: must be true or false")
        if self.excitation_mode not in ("random_walk", "dither"):
            raise ScenarioError(f"supervisor.excitation_mode: must be 'random_walk' or 'dither', "
                                f"got {self.excitation_mode!r}")


@dataclass
class _Probation:
    """A swapped-in model on probation: when it ends (s), the model it replaced, and the way
    the vessel made meanwhile (``SupervisorParams.probation_progress_min``)."""

    ends_s: float
    fast: Any
    dkr: Any
    version: int
    periods: int = 0
    far_periods: int = 0
    asked_m: float = 0.0
    first_d_m: float = math.nan
    last_d_m: float = math.nan

    def note(self, status: dict[str, Any], dt: float) -> None:
        """Count one control period of the cascade's :meth:`~CascadeController.status`; ``dt`` s."""
        self.periods += 1
        u_ref, d_g = float(status["u_ref"]), float(status["d_g"])
        if status["mode"] != "far" or not (math.isfinite(u_ref) and math.isfinite(d_g)):
            return
        self.far_periods += 1
        self.asked_m += abs(u_ref) * dt
        if not math.isfinite(self.first_d_m):
            self.first_d_m = d_g
        self.last_d_m = d_g


@dataclass
class _Job:
    """One background retrain."""

    start_t: float
    version: int
    thread: threading.Thread | None = None
    wall0: float = 0.0
    result: dict[str, Any] = field(default_factory=dict)


def _streams(data) -> list[tuple[np.ndarray, np.ndarray]]:
    """Contiguous ``(nu (T+1, 3), a (T, 2))`` streams of a TransitionSet."""
    out = []
    for s, e in data.segments():
        nu = np.vstack([data.nu[s:e], data.nu_next[e - 1:e]])
        out.append((nu, np.asarray(data.a[s:e])))
    return out


def _prediction_error(model, data, horizon: int, scale: np.ndarray | None = None) -> float:
    """Mean normalised open-loop RMSE over horizons 1..horizon on ``data`` (inf if unusable).

    Each velocity component is divided by ``scale`` (default: its standard deviation in
    ``data``).
    """
    from c3d_asv.koopman.metrics import multistep_predictions

    pred, true, valid = multistep_predictions(model, data, horizon=horizon)
    std = np.std(data.nu, axis=0) if scale is None else np.asarray(scale, dtype=float)
    std = np.where(std > 1e-9, std, 1.0)
    ok = valid[..., None] & np.isfinite(pred) & np.isfinite(true)
    if not ok.any():
        return math.inf
    err = np.where(ok, (pred - np.where(ok, true, 0.0)) / std, 0.0)
    return float(np.sqrt(np.sum(err**2) / ok.sum()))


def validate_in_simulation(*, model, outer: OuterLoopParams, lqr: KoopmanLQRParams, control_dt: float,
                           duration_s: float = 90.0, goal_distance_m: float = 10.0,
                           final_fraction: float = 0.5,
                           speed_limit: tuple[float, float, float] = (5.0, 5.0, 2.0)) -> tuple[bool, str]:
    """Algorithm 1's "validate the cascade controller in simulation", on the learned model.

    The only simulator of the changed vessel on board is the learned model itself: the
    cascade (with its LQR designed on ``model``) station-keeps a simulated vessel whose
    velocity follows the model's one-step map, re-lifted every step,
    :math:`\\nu_{k+1} = C(A\\,g(\\nu_k) + B h(a_k) + d)` (``h``, ``d`` and past commands as the
    model has them), and whose pose follows the kinematics
    (paper eq. (1)), toward three goals ``goal_distance_m`` away (bearings 0, 120 and 240 deg,
    goal headings 90 deg off the bearing). A model passes if every run stays finite and
    within ``speed_limit`` (m/s, m/s, rad/s) and ends closer to its goal than
    ``final_fraction`` times the start distance. This checks the inner loop on the model
    (bounded, making progress), not the outer loop's final accuracy, which even an exact
    model does not guarantee for an underactuated hull. A lifted model that is unstable
    outside its data, or whose LQR drives it into a spin, fails here even when its one-step
    predictions are good.

    Returns
    -------
    (ok, reason) : tuple of bool and str
    """
    from c3d_asv.vessel.observation import Observation

    lim = np.asarray(speed_limit, dtype=float)
    n = int(round(duration_s / control_dt))
    for k_goal, bearing in enumerate((0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)):
        goal = (goal_distance_m * math.cos(bearing), goal_distance_m * math.sin(bearing), bearing + math.pi / 2)
        try:
            ctl = CascadeController(model=model, outer=outer, lqr=lqr)
        except RiccatiError as exc:
            return False, f"no stabilising LQR: {exc}"
        ctl.reset(goal=goal)
        eta = np.zeros(3)
        nu = np.zeros(3)
        delay = int(getattr(model, "input_delay_steps", 0) or 0)
        history = np.zeros((delay, 2))
        input_map = getattr(model, "input_map", None)
        offset = np.asarray(getattr(model, "d", np.zeros(model.A.shape[0])), dtype=float)
        for k in range(n):
            t = k * control_dt
            a = ctl.command(Observation(t, eta.copy(), nu.copy(), t, t))
            z = model.lift_with_history(nu, history) if delay else model.lift(nu)
            w = np.asarray(input_map(a), dtype=float) if callable(input_map) else a
            nu_next = model.C @ (model.A @ z + model.B @ w + offset)
            if delay:
                history[:-1] = history[1:]
                history[-1] = a
            c, s_ = math.cos(eta[2]), math.sin(eta[2])
            eta = eta + control_dt * np.array([c * nu[0] - s_ * nu[1], s_ * nu[0] + c * nu[1], nu[2]])
            nu = nu_next
            if not (np.all(np.isfinite(nu)) and np.all(np.abs(nu) <= lim)):
                return False, f"simulated velocity left the limits at {t:.1f} s (goal {k_goal})"
        d = math.hypot(eta[0] - goal[0], eta[1] - goal[1])
        if not d <= final_fraction * goal_distance_m:
            return False, f"simulated vessel ended {d:.1f} m from goal {k_goal} ({goal_distance_m:g} m at start)"
    return True, ""


class C3DSupervisor:
    """Algorithm 1: station keeping, change point detection, excitation, retraining, swap.

    Parameters
    ----------
    model : DeepKoopman
        The nominal deep Koopman model (warm-start point of every retrain).
    nominal_data : TransitionSet, optional
        The data the nominal model was trained on (primes the detector's reference model).
    detector_data : TransitionSet, optional
        More nominal data for the reference of the nominal detector only, e.g. closed-loop runs
        (:func:`detector_prime_data`, as the detector's calibration used them).
    outer, lqr, cascade : OuterLoopParams, KoopmanLQRParams, CascadeParams
        Settings of the cascade.
    supervisor : SupervisorParams
        Settings of the state machine (``supervisor.detector``: the detector's settings,
        e.g. from :func:`calibrated_detector`; ``None``: the detector's defaults).
    control_dt : float
        Control period, s (random-walk hold and timing).
    name : str
        Name in the run log.
    """

    def __init__(self, *, model, nominal_data=None, detector_data=None, outer: OuterLoopParams = OuterLoopParams(),
                 lqr: KoopmanLQRParams = KoopmanLQRParams(), cascade: CascadeParams = CascadeParams(),
                 supervisor: SupervisorParams = SupervisorParams(), control_dt: float = 0.1,
                 name: str = "c3d") -> None:
        from c3d_asv.detection import CompositeDetector, DetectorParams

        if not isinstance(supervisor, SupervisorParams):
            raise ScenarioError(f"supervisor: expected SupervisorParams, got {type(supervisor).__name__}")
        if isinstance(control_dt, bool) or not isinstance(control_dt, (int, float)) or not control_dt > 0:
            raise ScenarioError(f"control_dt: must be > 0, got {control_dt!r}")
        self.name = name
        self.params = supervisor
        self.control_dt = float(control_dt)
        self._nominal = model
        self._nominal_fast = model.to_fast()
        self._nominal_data = nominal_data
        self.cascade = CascadeController(model=self._nominal_fast, outer=outer, lqr=lqr, cascade=cascade,
                                         name=name)
        self._detector_params = supervisor.detector if supervisor.detector is not None else DetectorParams()
        self._detector_class = CompositeDetector
        # primed with the nominal data once here (tens of ms each); runs and retrains copy them
        self._nominal_detector = self._primed_detector(self._detector_params, extra=detector_data)
        # the same for the detectors relearned after a retrain, with their own thresholds
        self._prior_detector = (self._primed_detector(self._relearned_params(provisional=False))
                                if self.params.detector_prior_weight > 0.0 else None)
        self._provisional_prior = (self._primed_detector(self._relearned_params(provisional=True))
                                   if self.params.detector_prior_weight > 0.0 and self._can_watch() else None)
        self.events: list[Event] = []
        self._job: _Job | None = None
        self.reset(goal=(0.0, 0.0, 0.0))

    # -- Controller contract --------------------------------------------------------------
    def reset(self, *, goal) -> None:
        """Start a run: the nominal model, a fresh detector, station keeping toward ``goal``."""
        self._join_job()
        self._job = None
        if self.cascade.inner.model is not self._nominal_fast:
            self.cascade.inner.set_model(self._nominal_fast)
            self.cascade.note_reverse_authority()
        self.cascade.reset(goal=goal)
        self._dkr = self._nominal
        self._version = 0
        self.events = []
        self.state = STATION_KEEPING
        self.detector = (self._nominal_detector.copy() if self._nominal_detector is not None
                         else self._detector_class(self._detector_params))
        # the last fresh sample: (t, nu, the command sent then, its tracking error)
        self._prev: tuple[float, np.ndarray, np.ndarray, float] | None = None
        self._vel_stamp = -math.inf
        self._last_nu: list[float] | None = None  # the last valid velocity sample
        self._rate_steps = self._rate_held = 0
        self._mute_signatures = False
        self._rate_checked = False
        self._pending_trigger: str | None = None
        self._retrain_starts: list[float] = []   # start times of this run's retrains, s
        self._relearn_until = -math.inf
        self._relearning = False
        self._watching = False   # a provisional detector watches the relearning minute
        self._exc_source = None
        self._exc_start = 0.0
        self._exc_data = None
        self._rec_t: list[float] = []
        self._rec_nu: list[np.ndarray] = []
        self._rec_a: list[np.ndarray | None] = []
        self._rec_held: list[int] = []
        self._held: list[tuple[float, np.ndarray, float]] = []  # held steps since the last fresh sample
        self._t = 0.0
        self._last_ignored_t = -math.inf
        self._probation: _Probation | None = None

    def set_goal(self, *, goal) -> None:
        """Go to ``goal`` mid-run (:meth:`CascadeController.set_goal`); the model, the detector and
        a relearning under way are kept (an excitation finishes first, then the vessel goes there)."""
        self.cascade.set_goal(goal=goal)

    def command(self, obs) -> np.ndarray:
        """One control period of Algorithm 1; ``(a_port, a_starboard)`` in [-1, 1], never NaN."""
        t = float(obs.t)
        t = t if math.isfinite(t) else self._t
        self._t = t
        problem, nu, fresh, held = self._classify(obs, t)
        record = "fresh" if fresh else ("held" if held else "break")
        if self.state == STATION_KEEPING:
            self._watch(t, nu, fresh)
        if self.state == EXCITING and t - self._exc_start >= self.params.excitation_s - 1e-9:
            self._end_excitation(t, nu, fresh)
        a = self._thrust(obs, t, problem, record)
        if self._probation is not None:
            if self.state != EXCITING and problem is None:
                self._probation.note(self.cascade.status(), self.control_dt)
            if t >= self._probation.ends_s - 1e-9:
                self._end_probation(t)
        plain = isinstance(a, np.ndarray) and a.shape == (2,) and a.dtype == np.float64
        a0, a1 = a.tolist() if plain else (float(a[0]), float(a[1]))
        if not (-1.0 <= a0 <= 1.0 and -1.0 <= a1 <= 1.0):  # (NaN too)
            if not (math.isfinite(a0) and math.isfinite(a1)):
                a0 = a1 = 0.0
            a = np.array([min(max(a0, -1.0), 1.0), min(max(a1, -1.0), 1.0)])
        elif not plain:
            a = np.array([a0, a1])
        if self._relearning:
            self._record_as(record, t, nu, a)
        self._remember(t, nu, a, fresh=fresh, held=held)
        return a

    def _classify(self, obs, t: float) -> tuple[str | None, np.ndarray | None, bool, bool]:
        """``(problem, nu, fresh, held)`` of a measurement (``problem`` None: valid data).

        A held velocity sample (its stamp did not advance: the first 0.5 s of a dropout, or a
        sensor slower than the loop) is not a new transition, nor is a value repeated bit for
        bit under a new stamp (a stuck driver; noisy measurements never repeat): the detector
        and the recorded data see a break there, not a vessel that stopped dead. A held sample
        between two fresh ones (a velocity sensor slower than the loop, or the first moments
        of a dropout) is ``held``: its step is filled in by interpolation once the next fresh
        sample arrives (one sensor period late); a dropout past the stale limit breaks.
        """
        problem = self.cascade.cascade_params.problem(obs)
        valid = problem is None
        nu = np.asarray(obs.nu, dtype=float) if valid else None
        stamp = float(obs.velocity_stamp) if valid else -math.inf
        advanced = valid and stamp > self._vel_stamp
        listed = nu.tolist() if valid else None
        fresh = advanced and (self._last_nu is None or listed != self._last_nu)
        held = (valid and not advanced and self._prev is not None
                and t > (self._held[-1][0] if self._held else self._prev[0]))
        if valid:
            self._vel_stamp = max(self._vel_stamp, stamp)
            self._last_nu = listed
            if not self._rate_checked:
                self._check_velocity_rate(t, advanced)
        return problem, nu, bool(fresh), bool(held)

    def _watch(self, t: float, nu: np.ndarray | None, fresh: bool) -> None:
        """Station keeping: end the relearning, or feed the detector; a manual trigger."""
        if self._relearning and t >= self._relearn_until - 1e-9:
            self._end_relearning()
        elif fresh and self._prev is not None and (not self._relearning or self._watching):
            for x, ax, ex, y in self._transitions_to(t, nu):
                try:
                    self.detector.update(x, ax, y, ex)
                except C3DInputError:
                    continue  # a malformed sample is skipped; the detector state is unchanged
                if self.detector.drift_detected:
                    self._on_alarm(t)
                    break
        if self._pending_trigger is not None and self.state == STATION_KEEPING:
            reason = self._pending_trigger
            self._pending_trigger = None
            self._event(t, "manual_trigger", {"reason": reason})
            self._start_excitation(t)

    def _end_excitation(self, t: float, nu: np.ndarray | None, fresh: bool) -> None:
        """The excitation is over: start the retrain on its data; restart both loops."""
        if fresh:
            self._record(t, nu, None)
        self._event(t, "excitation_end", {"samples": self._n_recorded()})
        self._exc_data = self._recorded_data()
        self._start_retrain(t, self._exc_data)
        self.cascade.restart_inner(bumpless=self.params.bumpless_transfer)
        self.cascade.outer.restart()

    def _thrust(self, obs, t: float, problem: str | None, record: str) -> np.ndarray:
        """This period's command of the current state (before the final clipping)."""
        if self.state == EXCITING:
            if problem is None:
                self.cascade.resume_if_failsafe(t)
                self._take_cascade_events()
                return self._excite(obs, record=record)
            a = self.cascade.command_checked(obs, problem)  # invalid data: zero thrust, a break
            self._take_cascade_events()
            self._record_break()
            return a
        if self.state == RETRAINING:
            self._poll_job(t)
        a = self.cascade.command_checked(obs, problem)
        if self.cascade.events:
            self._take_cascade_events()
        return a

    def _remember(self, t: float, nu: np.ndarray | None, a: np.ndarray, *, fresh: bool, held: bool) -> None:
        """Keep the last fresh sample (and the held steps since) for the next transitions."""
        e = self.cascade.tracking_error if self.state == STATION_KEEPING else 0.0
        e = e if math.isfinite(e) else 0.0
        if fresh:
            self._prev, self._held = (t, nu, a, e), []
        elif held and self._prev is not None:  # (a finished retrain may have reset it meanwhile)
            self._held.append((t, a, e))
        else:
            self._prev, self._held = None, []

    def _transitions_to(self, t: float, nu: np.ndarray):
        """The one-period transitions ``(nu_k, a_k, e_k, nu_k+1)`` from the last fresh sample to
        ``nu`` at ``t``, the held steps between them filled in by linear interpolation in time."""
        t_prev, nu_prev, a_prev, e_prev = self._prev
        if not self._held:
            return ((nu_prev, a_prev, e_prev, nu),)
        out, x, ax, ex = [], nu_prev, a_prev, e_prev
        for tj, aj, ej in self._held:
            y = _interpolated(t_prev, nu_prev, t, nu, tj)
            out.append((x, ax, ex, y))
            x, ax, ex = y, aj, ej
        out.append((x, ax, ex, nu))
        return out

    def status(self) -> dict[str, Any]:
        """The cascade's status plus ``state``, ``model_version`` and detector statistics."""
        s = self.cascade.status()
        s["state"] = self.state
        s["model_version"] = self._version
        det = self.detector
        s["detector_statistic"] = float(det.decision_statistic)
        s["detector_threshold"] = float(det.threshold)
        s["tracking_statistic"] = float(det.tracking_statistic)
        s["detector_active"] = float(self.state == STATION_KEEPING and (not self._relearning or self._watching))
        return s

    def install_model(self, model, *, t: float | None = None, reason: str = "installed") -> bool:
        """Swap in a deep Koopman model made elsewhere while running (e.g. one trained from the
        vessel's own logs with ``c3d train``), as an accepted retrain would be.

        The inner loop restarts on it (bumpless if ``bumpless_transfer``); it is on probation
        (``probation_s``: put back if it predicts the transitions since the swap worse than the
        model it replaced) and the detector relearns its reference over ``relearn_s``. Events
        ``model_installed`` and ``model_swap`` (or ``riccati_failed``). Call between control
        periods, while station keeping; later retrains warm-start from it.

        Parameters
        ----------
        model : DeepKoopman
            A fitted model (its :meth:`~c3d_asv.koopman.DeepKoopman.to_fast` copy runs in the loop).
        t : float, optional
            Time of the swap, s (default: the last control period's).
        reason : str
            Recorded with the event.

        Returns
        -------
        bool
            True if swapped in; False if its LQR has no stabilising solution (the model in use
            is kept).

        Raises
        ------
        C3DInputError
            While exciting or retraining (that retrain decides), or ``model`` is not a fitted
            deep Koopman model.
        """
        if self.state != STATION_KEEPING or self._job is not None:
            raise C3DInputError(f"install_model: only while station keeping (now {self.state})")
        if not (callable(getattr(model, "to_fast", None)) and callable(getattr(model, "retrain", None))):
            raise C3DInputError(f"install_model: expected a fitted DeepKoopman, got {type(model).__name__}")
        try:
            fast = model.to_fast()
        except RuntimeError as exc:  # not fitted
            raise C3DInputError(f"install_model: {exc}") from None
        t = self._t if t is None else float(t)
        if not self._swap_in(t, fast, model, self._version + 1):
            self._take_cascade_events()
            return False
        self._event(t, "model_installed", {"version": self._version, "reason": str(reason)})
        self._take_cascade_events()
        # as after a retrain: the detector relearns the vessel with the new model in the loop
        self._exc_data = None
        self._start_relearning(t)
        return True

    def trigger_retrain(self, *, reason: str = "manual") -> None:
        """Ask for a retrain at the next step (the paper's manual trigger in the lake tests)."""
        self._pending_trigger = str(reason)

    def close(self) -> None:
        """Wait for a background retrain, if any (call at the end of a run)."""
        self._join_job()

    @property
    def model(self):
        """The deep Koopman model in use."""
        return self._dkr

    @property
    def model_version(self) -> int:
        """0 for the nominal model, n after the n-th accepted retrain."""
        return self._version

    # -- alarms and excitation ------------------------------------------------------------
    def _check_velocity_rate(self, t: float, advanced: bool) -> None:
        """Say once (event ``"slow_velocity_sensor"``) if the velocity arrives slower than the
        control loop. The detector and the relearning work on one-period transitions; the
        steps between two samples are filled in by linear interpolation once the later sample
        arrives (:meth:`_transitions_to`), so the detector runs a sensor period late and the
        learnt model sees interpolated velocities. Judged on the first 100 valid steps."""
        self._rate_steps += 1
        self._rate_held += 0 if advanced else 1
        if self._rate_steps == 20 and self._rate_held > 0.3 * self._rate_steps:
            # interpolated steps do not follow the commands: the fault signatures would take
            # that for a fault (DetectorParams.residual_signatures); the channels still decide
            self._mute_signatures = True
            self._muted(self.detector)
        if self._rate_steps >= 100:
            self._rate_checked = True
            held = self._rate_held / self._rate_steps
            if held > 0.3:
                self._event(t, "slow_velocity_sensor", {
                    "held_fraction": held,
                    "fault_signatures_muted": self._mute_signatures,
                    "advice": "the velocity stamp did not advance in this fraction of control periods: "
                              "change detection and relearning interpolate between its samples and run a "
                              "sensor period late; running the control loop at the sensor's rate avoids it"})

    def _muted(self, detector):
        """``detector`` with its fault signatures muted if the velocity sensor is slow."""
        if self._mute_signatures and hasattr(detector, "mute_signatures"):
            detector.mute_signatures()
        return detector

    def _on_alarm(self, t: float) -> None:
        det = self.detector
        detail = {"test": det.alarm_source, "statistic": float(det.decision_statistic),
                  "tracking_statistic": float(det.tracking_statistic)}
        window = self.params.retrain_window_s
        recent = sum(1 for start in self._retrain_starts if t - start < window)
        if recent >= self.params.max_retrains:
            if t - self._last_ignored_t > 10.0:
                detail["ignored"] = "max_retrains reached"
                self._event(t, "detection", detail)
                self._last_ignored_t = t
            return
        self._event(t, "detection", detail)
        self._start_excitation(t)

    def _start_excitation(self, t: float) -> None:
        from c3d_asv.excitation import RandomWalkParams, RandomWalkSource

        rw = self.params.excitation
        if rw is None:
            rw = RandomWalkParams(std=self.params.dither_std) if self.params.excitation_mode == "dither" \
                else RandomWalkParams()
        self._exc_source = RandomWalkSource(rw, seed=self.params.excitation_seed + len(self._retrain_starts),
                                            control_dt=self.control_dt)
        self.state = EXCITING
        self._relearning = False
        self._probation = None   # a new retrain decides afresh
        self._exc_start = t
        self._clear_recording()
        self._event(t, "excitation_start", {"duration_s": self.params.excitation_s,
                                            "mode": self.params.excitation_mode})

    def _excite(self, obs, *, record: str = "fresh") -> np.ndarray:
        walk = self._exc_source.next()
        if self.params.excitation_mode == "dither":
            base = self.cascade.command_checked(obs, None)
            self._take_cascade_events()
            a = np.clip(np.asarray(base, dtype=float) + walk, -1.0, 1.0)
            self.cascade.note_command(a, replace_last=True)
        else:
            a = walk
            self.cascade.note_command(a)
        self._record_as(record, float(obs.t), obs.nu, a)
        return a

    # -- recording of transitions ---------------------------------------------------------
    def _clear_recording(self) -> None:
        self._rec_t, self._rec_nu, self._rec_a = [], [], []
        self._rec_held: list[int] = []   # indices of held steps waiting for the next fresh sample

    def _n_recorded(self) -> int:
        # held steps still waiting for their velocity are not counted yet
        return sum(1 for a in self._rec_a if a is not None) - len(self._rec_held)

    def _record(self, t: float, nu: np.ndarray, a: np.ndarray | None) -> None:
        nu = np.array(nu, dtype=float)
        if self._rec_held:
            # fill the held steps in between by interpolation from the sample before them
            i0 = self._rec_held[0] - 1
            if i0 >= 0 and math.isfinite(self._rec_t[i0]) and t > self._rec_t[i0]:
                for i in self._rec_held:
                    self._rec_nu[i] = _interpolated(self._rec_t[i0], self._rec_nu[i0], t, nu, self._rec_t[i])
                self._rec_held = []
            else:
                self._unheld()
        self._rec_t.append(t)
        self._rec_nu.append(nu)
        self._rec_a.append(None if a is None else np.array(a, dtype=float))

    def _record_as(self, kind: str, t: float, nu, a: np.ndarray) -> None:
        """Record a step: ``kind`` "fresh" (its sample), "held" (its velocity filled in later)
        or "break"."""
        if kind == "fresh":
            self._record(t, np.asarray(nu, dtype=float), a)
        elif kind == "held":
            self._record_held(t, a)
        else:
            self._record_break()

    def _record_held(self, t: float, a: np.ndarray) -> None:
        """A step whose velocity sample was held: its command now, its velocity later."""
        self._rec_held.append(len(self._rec_t))
        self._rec_t.append(t)
        self._rec_nu.append(np.full(3, np.nan))
        self._rec_a.append(np.array(a, dtype=float))

    def _unheld(self) -> None:
        """Held steps that no fresh sample followed become breaks."""
        for i in self._rec_held:
            self._rec_t[i], self._rec_a[i] = math.nan, None
        self._rec_held = []

    def _record_break(self) -> None:
        self._unheld()
        self._rec_t.append(math.nan)
        self._rec_nu.append(np.full(3, np.nan))
        self._rec_a.append(None)

    def _recorded_data(self):
        """The recorded samples as a TransitionSet (a break or a missing command splits it)."""
        from c3d_asv.koopman import TransitionSet

        self._unheld()
        parts = []
        t_seg: list[float] = []
        nu_seg: list[np.ndarray] = []
        a_seg: list[np.ndarray] = []

        def flush() -> None:
            if len(a_seg) >= 1 and len(nu_seg) == len(a_seg) + 1:
                parts.append(TransitionSet.from_trajectory(t=np.array(t_seg), nu=np.array(nu_seg),
                                                           a=np.array(a_seg), episode=len(parts)))

        for tt, nu, a in zip(self._rec_t, self._rec_nu, self._rec_a):
            if not math.isfinite(tt):
                # a break: the segment's last command has no successor sample; drop it so the
                # segment's transitions survive
                if nu_seg and len(nu_seg) == len(a_seg):
                    a_seg = a_seg[:-1]
                flush()
                t_seg, nu_seg, a_seg = [], [], []
                continue
            t_seg.append(tt)
            nu_seg.append(nu)
            if a is None:                       # no command after this sample: end of a segment
                flush()
                t_seg, nu_seg, a_seg = [], [], []
                continue
            a_seg.append(a)
        # a segment whose last sample has a command but no successor: drop that command
        if nu_seg and len(nu_seg) == len(a_seg):
            a_seg = a_seg[:-1]
        flush()
        return TransitionSet.concat(parts)

    # -- retraining -----------------------------------------------------------------------
    def _start_retrain(self, t: float, data) -> None:
        from c3d_asv.koopman import TransitionSet

        self.state = RETRAINING
        self._retrain_starts.append(float(t))
        job = _Job(start_t=t, version=self._version + 1)
        self._event(t, "retrain_start", {"samples": len(data), "version": job.version})
        old = self._dkr
        budget = None if self.params.deterministic else self.params.retrain_budget_s
        params = self.params
        lqr_params = self.cascade.inner.params
        outer_params = self.cascade.outer.params
        control_dt = self.control_dt

        nominal = self._nominal_data
        rehearsal = params.rehearsal_s

        def work() -> None:
            res = job.result
            try:
                n = len(data)
                n_hold = max(params.accept_horizon + 1, int(round(params.holdout_fraction * n)))
                if n - n_hold < 20:
                    raise DegenerateDataError(f"only {n} excitation samples")
                train = data.subset(np.arange(0, n - n_hold))
                hold = data.subset(np.arange(n - n_hold, n))
                old_err = _prediction_error(old.to_fast(), hold, params.accept_horizon)
                res.update(old_error=old_err, candidates=[])
                best = None
                candidates: list[tuple[str, float]] = []
                if params.adaptation in ("refit", "both"):
                    candidates += [("prior_weight", float(w)) for w in params.prior_weights]
                if params.adaptation in ("retrain", "both"):
                    candidates += [("rehearsal_s", float(s)) for s in rehearsal]
                has_nominal = nominal is not None and len(nominal) > 0
                for kind, amount in candidates:
                    method = "refit" if kind == "prior_weight" else "retrain"
                    if not callable(getattr(old, method, None)):
                        res["candidates"].append({kind: amount, "error": f"the model has no {method}()"})
                        continue
                    try:
                        if kind == "prior_weight":
                            new = old.refit(train, prior=nominal if has_nominal else None, prior_weight=amount)
                        else:
                            parts = [train]
                            if amount > 0 and has_nominal:
                                k = min(len(nominal), int(round(amount / control_dt)))
                                parts.append(nominal.subset(np.arange(k)))
                            new = old.retrain(TransitionSet.concat(parts), max_wall_s=budget)
                        new_fast = new.to_fast()
                    except (C3DInputError, ArithmeticError, RuntimeError, ValueError) as exc:
                        res["candidates"].append({kind: amount, "error": f"{type(exc).__name__}: {exc}"})
                        continue
                    err = _prediction_error(new_fast, hold, params.accept_horizon)
                    if params.validate:
                        ok, why = validate_in_simulation(model=new_fast, outer=outer_params, lqr=lqr_params,
                                                         control_dt=control_dt)
                    else:
                        try:
                            solve_gain(A=new_fast.A, B=new_fast.B, C=new_fast.C, params=lqr_params)
                            ok, why = True, ""
                        except RiccatiError as exc:
                            ok, why = False, f"no stabilising LQR: {exc}"
                    res["candidates"].append({kind: amount, "error": err, "valid": ok, "why": why})
                    if ok and math.isfinite(err) and (best is None or err < best[0]):
                        best = (err, new, new_fast)
                if best is None:
                    res.update(accepted=False, reason="no candidate passed the validation in simulation"
                               if params.validate else "no candidate has a stabilising LQR")
                    return
                res.update(new_error=best[0], model=best[1], fast=best[2])
                if not best[0] < (1.0 - params.accept_margin) * old_err:
                    res.update(accepted=False, reason="new model does not predict the new data better")
                    return
                res.update(accepted=True, reason=None)
            except (C3DInputError, ArithmeticError, RuntimeError, ValueError) as exc:
                res.update(accepted=False, reason=f"{type(exc).__name__}: {exc}")

        job.wall0 = time.perf_counter()
        job.thread = threading.Thread(target=work, name="c3d-retrain", daemon=True)
        job.thread.start()
        self._job = job

    def _poll_job(self, t: float) -> None:
        job = self._job
        if job is None:
            return
        if self.params.deterministic:
            if t - job.start_t < self.params.retrain_budget_s - 1e-9:
                return
            job.thread.join()
        elif job.thread.is_alive():
            return
        self._finish_job(t, job)

    def _finish_job(self, t: float, job: _Job) -> None:
        res = job.result
        wall = time.perf_counter() - job.wall0
        accepted = bool(res.get("accepted", False))
        reason = res.get("reason")
        self._job = None
        if accepted:
            # the swap's event (or riccati_failed) follows retrain_done in the log
            if not self._swap_in(t, res["fast"], res["model"], job.version):
                accepted, reason = False, "no stabilising LQR"
        self._event(t, "retrain_done", {
            "start_s": job.start_t, "end_s": t, "wall_s": wall, "accepted": accepted, "reason": reason,
            "old_error": res.get("old_error"), "new_error": res.get("new_error"), "version": job.version,
            "candidates": res.get("candidates", [])})
        self._take_cascade_events()
        self.state = STATION_KEEPING
        # accepted or not, the vessel is now described by the new data: the detector relearns
        self._start_relearning(t)

    def _start_relearning(self, t: float) -> None:
        """Station keeping goes on while the detector relearns the vessel (``relearn_s``) from
        the transitions recorded from now on."""
        self._prev, self._held = None, []
        self._relearning = True
        self._relearn_until = t + self.params.relearn_s
        self._clear_recording()
        self._watching = False
        if self.params.relearn_s <= 0.0:
            self._end_relearning()
        else:
            self._watch_relearning()

    def _watch_relearning(self) -> None:
        """Put the provisional detector on watch for the relearning minute
        (``SupervisorParams.watch_relearning``): its reference the excitation's data, with the
        nominal data as a down-weighted prior, its threshold ``residual_h_provisional``."""
        if not self._can_watch() or self._exc_data is None or not len(self._exc_data):
            return
        detector, primed = self._relearned_detector([self._exc_data], provisional=True)
        if primed:
            self.detector = detector
            self._watching = True

    def _swap_in(self, t: float, fast, dkr, version: int) -> bool:
        """:meth:`_use_model` for a new model, which then is on probation; False if it has no
        stabilising LQR (the model in use kept, no probation)."""
        before = (self.cascade.inner.model, self._dkr, self._version)
        if not self._use_model(t, fast, dkr, version):
            return False
        self._begin_probation(t, *before)
        return True

    def _use_model(self, t: float, fast, dkr, version: int) -> bool:
        """Swap ``fast`` (of ``dkr``, model ``version``) into the cascade and restart its inner
        loop; False (the model in use kept) if it has no stabilising LQR."""
        name = "nominal" if version == 0 else f"retrain-{version}"
        if not self.cascade.set_model(fast, t=t, version=name):
            return False
        self._dkr = dkr
        self._version = version
        self.cascade.restart_inner(bumpless=self.params.bumpless_transfer)
        return True

    # -- probation of a new model (SupervisorParams.probation_s) ---------------------------
    def _begin_probation(self, t: float, fast, dkr, version: int) -> None:
        """Put the model just swapped in on probation; ``fast, dkr, version``: the model before."""
        span = self.params.probation_s
        self._probation = _Probation(float(t) + span, fast, dkr, int(version)) if span > 0.0 else None

    def _end_probation(self, t: float) -> None:
        """Keep the new model, or put the old one back if it predicts the data since the swap
        better (``SupervisorParams.probation_s``)."""
        pb, self._probation = self._probation, None
        data = self._recorded_data()
        h = self.params.accept_horizon
        if pb is None or len(data) <= h:
            return
        # in the spread of the nominal (random-walk) data: station keeping leaves the sway of
        # the data since the swap at the noise level, which the data's own spread would inflate
        nominal = self._nominal_data
        scale = np.std(nominal.nu, axis=0) if nominal is not None and len(nominal) else None
        try:
            old_err = _prediction_error(pb.fast, data, h, scale)
            new_err = _prediction_error(self.cascade.inner.model, data, h, scale)
        except (C3DInputError, ArithmeticError, ValueError):
            return  # data it cannot judge on: the new model stays
        detail = {"version": self._version, "samples": len(data), "old_error": old_err, "new_error": new_err}
        stalled = self._stalled(pb)
        if stalled is not None:
            detail.update(stalled)
        if not new_err > (1.0 + self.params.probation_margin) * old_err and not (stalled or {}).get("stalled"):
            self._event(t, "probation_passed", detail)
            return
        self._event(t, "probation_failed", detail)
        self._use_model(t, pb.fast, pb.dkr, pb.version)
        self._take_cascade_events()

    def _stalled(self, pb: _Probation) -> dict[str, Any] | None:
        """The way made in the probation, if it can be judged (``probation_progress_min``):
        ``{"made_m", "asked_m", "stalled"}``, else None."""
        lo = self.params.probation_progress_min
        if lo <= 0.0 or pb.periods == 0 or pb.far_periods < 0.9 * pb.periods:
            return None
        if pb.asked_m < 0.25 * self.cascade.outer.params.u_max * self.params.probation_s:
            return None
        made = pb.first_d_m - pb.last_d_m
        return {"made_m": made, "asked_m": pb.asked_m, "stalled": bool(made < lo * pb.asked_m)}

    def _end_relearning(self) -> None:
        if self._probation is not None:   # a relearning shorter than the probation ends it
            self._end_probation(self._t)
        streams = [self._exc_data]
        recorded = self._recorded_data()
        if len(recorded):
            streams.append(recorded)
        self.detector, _ = self._relearned_detector(streams, provisional=False)
        self._relearning = False
        self._watching = False
        self._clear_recording()
        self._prev, self._held = None, []
        self._event(self._t, "detector_reset", {"samples": int(sum(len(s) for s in streams if s is not None))})

    def _join_job(self) -> None:
        job = self._job
        if job is not None and job.thread is not None:
            job.thread.join()

    # -- helpers --------------------------------------------------------------------------
    def _primed_detector(self, params, extra=None):
        """A detector with ``params`` primed with the nominal data and ``extra`` data (None
        without nominal data, or if they are too few to prime it)."""
        nominal = self._nominal_data
        if nominal is None or not len(nominal):
            return None
        det = self._detector_class(params)
        try:
            det.prime(_streams(nominal) + (_streams(extra) if extra is not None and len(extra) else []))
        except (C3DInputError, ArithmeticError):
            return None
        return det

    def _can_watch(self) -> bool:
        """Whether a provisional detector can watch the relearning minute."""
        return self.params.watch_relearning and getattr(self._detector_params, "residual_h_provisional", None) is not None

    def _relearned_params(self, *, provisional: bool):
        """Detector settings after a retrain: the threshold calibrated for a relearned reference,
        or for the provisional one (one for every channel, as :func:`calibrated_detector`
        calibrates them)."""
        params = self._detector_params
        h = getattr(params, "residual_h_provisional" if provisional else "residual_h_relearned", None)
        return params if h is None else _one_threshold(params, h)

    def _relearned_detector(self, datasets, *, provisional: bool):
        """A detector after a retrain: its reference from ``datasets`` (the excitation, and the
        relearning minute once it is over), with the nominal data as a down-weighted prior when
        configured; the provisional one watches the relearning minute.

        Returns
        -------
        detector
        primed : bool
            False if the data were too few to prime it (it then learns its reference online).
        """
        detector = self._muted(self._detector_class(self._relearned_params(provisional=provisional)))
        prior = self._provisional_prior if provisional else self._prior_detector
        streams = []
        for data in datasets:
            if data is not None and len(data):
                streams.extend(_streams(data))
        if prior is not None and streams:
            # the nominal data as a down-weighted prior of the relearned reference
            n_new = sum(len(a) for _, a in streams)
            detector = self._muted(prior.copy())
            detector.discount_reference(
                weight=min(1.0, self.params.detector_prior_weight * n_new / len(self._nominal_data)))
        if not streams:
            return detector, False
        try:
            detector.prime(streams)
        except (C3DInputError, ArithmeticError):
            return detector, False  # too little data: the detector learns its reference online instead
        return detector, True

    def _take_cascade_events(self) -> None:
        if self.cascade.events:
            self.events.extend(self.cascade.events)
            self.cascade.events.clear()

    def _event(self, t: float, kind: str, detail: dict) -> None:
        self.events.append(Event(float(t), kind, dict(detail)))
