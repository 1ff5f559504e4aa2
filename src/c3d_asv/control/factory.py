"""Controllers by name: ``pid``, ``c3d-nominal``, ``c3d``, ``oracle``."""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any

from c3d_asv.control.cascade import CascadeController, CascadeParams
from c3d_asv.control.lqr import KoopmanLQRParams
from c3d_asv.control.oracle import OracleController, OracleParams
from c3d_asv.control.outer import OuterLoopParams
from c3d_asv.control.pid import PIDController, PIDParams
from c3d_asv.control.supervisor import (
    C3DSupervisor,
    DetectorCalibration,
    NominalTraining,
    SupervisorParams,
    calibrated_detector,
    detector_prime_data,
    log_calibrated_detector,
    nominal_model,
    plant_nominal_model,
    training_key,
)
from c3d_asv.errors import RiccatiError, ScenarioError
from c3d_asv.vessel import Environment

__all__ = ["ControllerSettings", "CONTROLLER_NAMES", "OVERRIDABLE_PARTS", "make_controller", "nominal_cascade"]

#: The controllers :func:`make_controller` builds.
CONTROLLER_NAMES = ("pid", "c3d-nominal", "c3d", "oracle")


@dataclass(frozen=True)
class ControllerSettings:
    """Every controller setting in one frozen object.

    Parameters
    ----------
    outer : OuterLoopParams
        Outer loop (shared by ``c3d-nominal``, ``c3d`` and ``oracle``).
    lqr : KoopmanLQRParams
        Inner loop weights.
    cascade : CascadeParams
        Failsafe settings (also used by ``pid``).
    pid : PIDParams
        PID baseline gains.
    oracle : OracleParams
        Oracle linearisation.
    oracle_lqr : KoopmanLQRParams
        The oracle's LQR weights. Its model holds the delay and lag states, so it takes the
        faster weights the outer loop was tuned with (``benchmarks/tune_outer.py``); ``lqr``
        (tuned for the learned model, which has no delay states) would slow it down. With the
        command-rate weight of ``lqr`` (r_rate 2) its yaw-rate weight is 80 (was 20 without):
        on tuning problems (nominal and changed, objective mean distance m + mean heading rad
        over the paper's window / over the last 60 s) seeds 1048-1079 1.510 / 1.581 -> 1.458 /
        1.432 (rate weight alone 1.507 / 1.575), held out 1096-1127 1.698 / 1.727 -> 1.658 /
        1.646, command change per period 0.27-0.36 -> 0.15-0.21.
    supervisor : SupervisorParams
        Algorithm 1 state machine.
    nominal : NominalTraining
        How the nominal deep Koopman model is trained.
    calibration : DetectorCalibration
        How the detector thresholds are calibrated (when ``supervisor.detector`` is None).
    """

    outer: OuterLoopParams = OuterLoopParams()
    lqr: KoopmanLQRParams = KoopmanLQRParams()
    cascade: CascadeParams = CascadeParams()
    pid: PIDParams = PIDParams()
    oracle: OracleParams = OracleParams()
    oracle_lqr: KoopmanLQRParams = KoopmanLQRParams(q_i=(0.5, 2.0), q=(2.0, 0.0, 80.0), r=(1.0, 1.0),
                                                    r_rate=(2.0, 2.0))
    supervisor: SupervisorParams = SupervisorParams()
    nominal: NominalTraining = NominalTraining()
    calibration: DetectorCalibration = DetectorCalibration()

    def with_overrides(self, overrides: Mapping[str, Mapping[str, Any]]) -> ControllerSettings:
        """These settings with some plain fields replaced (a scenario file's ``[controller.*]``).

        Parameters
        ----------
        overrides : mapping
            ``{part: {field: value}}`` with ``part`` one of :data:`OVERRIDABLE_PARTS` and
            numbers, booleans, strings or lists of numbers as values (a list becomes a tuple).
            Fields that hold a nested object (e.g. ``supervisor.detector``) are not settable
            this way.

        Raises
        ------
        ScenarioError
            One line naming ``controller.<part>.<field>`` and what is allowed.
        """
        if not isinstance(overrides, Mapping):
            raise ScenarioError(f"controller: must be a table of {', '.join(OVERRIDABLE_PARTS)}")
        out = self
        for part, values in overrides.items():
            if part not in OVERRIDABLE_PARTS:
                raise ScenarioError(f"controller.{part}: unknown part; allowed: {', '.join(OVERRIDABLE_PARTS)}")
            if not isinstance(values, Mapping):
                raise ScenarioError(f"controller.{part}: must be a table of field = value")
            current = getattr(out, part)
            known = {f.name: getattr(current, f.name) for f in dataclasses.fields(current)}
            changes = {}
            for name, value in values.items():
                if name not in known:
                    raise ScenarioError(f"controller.{part}.{name}: unknown field; known: "
                                        f"{', '.join(n for n, v in known.items() if _plain(v))}")
                changes[name] = _override_value(f"controller.{part}.{name}", known[name], value)
            try:
                out = replace(out, **{part: replace(current, **changes)})
            except (ScenarioError, TypeError, ValueError) as exc:
                raise ScenarioError(f"controller.{part}: {exc}") from None
        return out

    def with_options(self, *, detector_weather: str | None = None, detector_logs: str | None = None,
                     velocity_lowpass_s: float | None = None) -> ControllerSettings:
        """These settings with the command-line options that were given (None: keep).

        Parameters
        ----------
        detector_weather : {"tuning", "operating"}, optional
            ``calibration.weather`` (``--detector-weather``).
        detector_logs : str, optional
            ``calibration.logs`` (``--detector-logs``).
        velocity_lowpass_s : float, optional
            ``cascade.velocity_lowpass_s``, s (``--velocity-lowpass``).
        """
        out = self
        if detector_weather is not None:
            out = replace(out, calibration=replace(out.calibration, weather=detector_weather))
        if detector_logs is not None:
            out = replace(out, calibration=replace(out.calibration, logs=str(detector_logs)))
        if velocity_lowpass_s is not None:
            out = replace(out, cascade=replace(out.cascade, velocity_lowpass_s=float(velocity_lowpass_s)))
        return out


#: The parts of :class:`ControllerSettings` a scenario file may override.
OVERRIDABLE_PARTS = ("outer", "lqr", "cascade", "pid", "oracle_lqr", "supervisor", "calibration", "nominal")


def _plain(value: Any) -> bool:
    """A number, boolean, string or tuple of numbers: settable from a file (an optional
    object that defaults to None is not)."""
    if isinstance(value, (bool, int, float, str)):
        return True
    return isinstance(value, tuple) and _numbers(value)


def _numbers(values) -> bool:
    """Every item a number (booleans are not)."""
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _override_value(where: str, default: Any, value: Any) -> Any:
    """``value`` converted to the kind of ``default`` (a list to a tuple, an int to a float)."""
    if not _plain(default):
        raise ScenarioError(f"{where}: not settable from a file (an object: set it with ControllerSettings in Python)")
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ScenarioError(f"{where}: must be true or false, got {value!r}")
        return value
    if isinstance(default, str):
        if not isinstance(value, str):
            raise ScenarioError(f"{where}: must be a string, got {value!r}")
        return value
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or not value or not _numbers(value):
            raise ScenarioError(f"{where}: must be a list of numbers (like {list(default)}), got {value!r}")
        return tuple(float(v) for v in value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ScenarioError(f"{where}: must be a number, got {value!r}")
    if isinstance(default, int) and isinstance(value, int):
        return int(value)
    if not math.isfinite(float(value)) and not (isinstance(default, float) and math.isinf(default)):
        raise ScenarioError(f"{where}: must be finite, got {value!r}")
    return float(value)


def make_controller(name: str, *, plant, vessel=None, settings: ControllerSettings = ControllerSettings(),
                    cache_dir: str | os.PathLike | None = None, nominal_plant=None,
                    nominal_plant_key: str | None = None):
    """Build a controller for ``plant``.

    Parameters
    ----------
    name : str
        One of :data:`CONTROLLER_NAMES`.
    plant : Plant
        The plant the controller will drive (its ``control_dt``; the oracle also reads its
        true, current configuration).
    vessel : VesselParams, optional
        The *nominal* vessel, for the nominal Koopman model (default: ``plant.base_params``
        of the built-in simulator). A plant without ``base_params`` that can be reset and
        stepped is learnt from itself: its own random walk trains the nominal model and the
        detector is calibrated on its own closed-loop runs (:func:`plant_nominal_model`; the
        plant is driven before the run, which resets it). Otherwise the WAM-V 16 preset.
    nominal_plant : Plant, optional
        The plant learnt from in that case, if not ``plant`` itself: the nominal vessel, for a
        plant that changes itself during a run (the scenario's ``[vessel]
        nominal_plant_kwargs``).
    nominal_plant_key : str, optional
        A name for that plant that changes whenever what it does could: one process then
        drives it for its learning data once (``plant_key`` of :func:`plant_nominal_model`).
    settings : ControllerSettings
        All settings.
    cache_dir : path, optional
        Where the nominal model is cached (default: the user cache folder).

    Raises
    ------
    ScenarioError
        Unknown name; LQR weights (``lqr``, ``oracle_lqr``) that give no stabilising gain
        for the controller's model.
    """
    try:
        return _make(name, plant=plant, vessel=vessel, settings=settings, cache_dir=cache_dir,
                     nominal_plant=nominal_plant, nominal_plant_key=nominal_plant_key)
    except RiccatiError as exc:
        part = "oracle_lqr" if name == "oracle" else "lqr"
        raise ScenarioError(f"controller.{part}: these weights give {name} no stabilising LQR gain "
                            f"for its model ({exc})") from None


def nominal_cascade(model, *, settings: ControllerSettings = ControllerSettings()) -> CascadeController:
    """``c3d-nominal``: the cascade on a nominal deep Koopman ``model``, with ``settings``' outer
    loop, LQR and cascade settings (no detection, no retraining)."""
    return CascadeController(model=model.to_fast(), outer=settings.outer, lqr=settings.lqr,
                             cascade=settings.cascade, name="c3d-nominal")


def _make(name: str, *, plant, vessel, settings: ControllerSettings, cache_dir, nominal_plant=None,
          nominal_plant_key=None):
    """:func:`make_controller`'s body."""
    if name not in CONTROLLER_NAMES:
        raise ScenarioError(f"controller: must be one of {', '.join(CONTROLLER_NAMES)}; got {name!r}")
    if not isinstance(settings, ControllerSettings):
        raise ScenarioError(f"settings: expected ControllerSettings, got {type(settings).__name__}")
    control_dt = float(getattr(plant, "control_dt", 0.1))
    if name == "pid":
        return PIDController(params=replace(settings.pid, control_dt=control_dt), cascade=settings.cascade)
    if name == "oracle":
        return OracleController(plant=plant, outer=settings.outer, lqr=settings.oracle_lqr,
                                cascade=settings.cascade, oracle=settings.oracle)
    if vessel is None:
        vessel = getattr(plant, "base_params", None)
    physics_dt = float(getattr(plant, "physics_dt", 0.01))
    learn_from = None   # a plant known only through the Plant contract: its own random walk
    if vessel is None and callable(getattr(plant, "reset", None)) and callable(getattr(plant, "step", None)):
        learn_from = nominal_plant if nominal_plant is not None else plant
        model, data, key = plant_nominal_model(plant=learn_from, training=settings.nominal, cache_dir=cache_dir,
                                               plant_key=nominal_plant_key)
    else:
        if vessel is None:
            from c3d_asv.vessel import wamv16

            vessel = wamv16()
        model, data = nominal_model(vessel=vessel, training=settings.nominal, control_dt=control_dt,
                                    physics_dt=physics_dt, cache_dir=cache_dir)
        key = training_key(vessel=vessel, training=settings.nominal, control_dt=control_dt, physics_dt=physics_dt)
    if name == "c3d-nominal":
        return nominal_cascade(model, settings=settings)
    sup = settings.supervisor
    if sup.detector is None and settings.calibration.enabled:
        environment = getattr(plant, "environment", None) if settings.calibration.weather == "operating" else None
        if not isinstance(environment, Environment):
            environment = None   # a plant that does not say its weather (a real boat): the tuning problems'
        det = calibrated_detector(model=model, nominal_data=data, calibration=settings.calibration,
                                  outer=settings.outer, lqr=settings.lqr, vessel=vessel, control_dt=control_dt,
                                  physics_dt=physics_dt, cache_dir=cache_dir, cache_key=key,
                                  relearn_prime_s=sup.excitation_s + sup.relearn_s,
                                  provisional_prime_s=sup.excitation_s if sup.watch_relearning else None,
                                  relearn_prior_weight=sup.detector_prior_weight, environment=environment,
                                  plant=learn_from)
        extra = detector_prime_data(model=model, calibration=settings.calibration, outer=settings.outer,
                                    lqr=settings.lqr, vessel=vessel, control_dt=control_dt, physics_dt=physics_dt,
                                    cache_dir=cache_dir, cache_key=key, environment=environment, plant=learn_from)
        if settings.calibration.logs:
            det, logs = log_calibrated_detector(det, logs=settings.calibration.logs, nominal_data=data,
                                                calibration=settings.calibration, vessel=vessel,
                                                control_dt=control_dt)
            if extra is not None:
                from c3d_asv.koopman import TransitionSet

                logs = TransitionSet.concat([extra, logs])
            extra = logs
        sup = replace(sup, detector=det)
    else:
        extra = None
    return C3DSupervisor(model=model, nominal_data=data, detector_data=extra, outer=settings.outer, lqr=settings.lqr,
                         cascade=settings.cascade, supervisor=sup, control_dt=control_dt, name="c3d")
