"""Helpers shared by the ``test_reliability_*`` files (not tests themselves).

A small deep Koopman model of the nominal WAM-V 16 (trained once per test process on a short
random walk, a few seconds), C3D supervisors and cascades built on it, and a station-keeping
scenario that starts next to its goal so that faults can hit station keeping after a few
seconds. Closed loops always run on the simulator.
"""

from __future__ import annotations

import functools
import math

from c3d_asv.control.cascade import CascadeController
from c3d_asv.control.supervisor import C3DSupervisor, NominalTraining, SupervisorParams, nominal_model
from c3d_asv.detection import DetectorParams
from c3d_asv.experiments.scenario import scenario_from_dict
from c3d_asv.koopman import DKRParams
from c3d_asv.vessel import wamv16

#: Settings of the small nominal model (short data, few epochs: good enough to keep station).
SMALL_TRAINING = NominalTraining(duration_s=200.0, seed=3, dkr=DKRParams(epochs=80))

#: A detector that never alarms (failed-learning tests trigger retrains by hand).
SILENT_DETECTOR = DetectorParams(tests=("tracking",), c2=math.inf)


@functools.lru_cache(maxsize=None)
def small_nominal():
    """``(DeepKoopman, TransitionSet)``: the small nominal model and its data (cached)."""
    return nominal_model(vessel=wamv16(), training=SMALL_TRAINING, use_cache=False)


def station_scenario(*, duration_s: float = 60.0, goal=(6.0, -4.0, 35.0), wind_mps: float = 2.0):
    """Station keeping next to the goal (1.5 m away) in a light breeze."""
    gx, gy, gdeg = goal
    return scenario_from_dict({
        "name": "reliability",
        "duration_s": duration_s,
        "initial": {"x_m": gx - 1.0, "y_m": gy + 1.1, "heading_deg": gdeg - 20.0},
        "goal": {"x_m": gx, "y_m": gy, "heading_deg": gdeg},
        "environment": {"wind": {"speed_mps": wind_mps, "direction_deg": 200.0, "gust_std_mps": 0.0,
                                 "gust_tau_s": 2.0}},
    }, source="reliability")


def cascade(name: str = "c3d-nominal") -> CascadeController:
    """The C3D nominal cascade on the small model."""
    model, _ = small_nominal()
    return CascadeController(model=model.to_fast(), name=name)


def supervisor(*, model=None, detector=None, **settings) -> C3DSupervisor:
    """A C3D supervisor on the small model (``settings`` go to SupervisorParams)."""
    base, data = small_nominal()
    params = SupervisorParams(**{"excitation_s": 20.0, "retrain_budget_s": 5.0, "max_retrains": 1, **settings},
                              detector=detector)
    return C3DSupervisor(model=base if model is None else model, nominal_data=data, supervisor=params)


@functools.lru_cache(maxsize=None)
def small_detector():
    """Detector thresholds calibrated on nominal closed-loop runs of the small model (cached)."""
    from c3d_asv.control.supervisor import DetectorCalibration, calibrated_detector

    model, data = small_nominal()
    return calibrated_detector(model=model, nominal_data=data,
                               calibration=DetectorCalibration(n_runs=4, run_s=80.0))


def make(name: str, plant):
    """Controller factory for the fault campaign: ``pid`` and ``oracle`` as in the project,
    ``c3d-nominal`` and ``c3d`` on the small model (the supervisor with its calibrated detector)."""
    from c3d_asv.control.factory import make_controller

    if name in ("pid", "oracle"):
        return make_controller(name, plant=plant)
    if name == "c3d-nominal":
        return cascade()
    if name == "c3d":
        return supervisor(detector=small_detector())
    raise ValueError(f"unknown controller {name!r}")
