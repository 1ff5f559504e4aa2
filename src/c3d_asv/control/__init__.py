"""Control (paper section II.B.3 and Algorithm 1).

- :class:`LyapunovOuterLoop`, :class:`OuterLoopParams`: the switched Lyapunov outer loop.
- :class:`KoopmanLQR`, :class:`KoopmanLQRParams`: LQR with integrator on a lifted linear model.
- :class:`CascadeController`: outer loop + inner loop on a model (``c3d-nominal``).
- :class:`C3DSupervisor`: Algorithm 1 (detection, excitation, retraining, swap) (``c3d``).
- :class:`PIDController`: the PID baseline (``pid``).
- :class:`OracleController`: the cascade on the true, linearised vessel model (``oracle``).
- :func:`make_controller`, :class:`ControllerSettings`: controllers by name.
"""

from c3d_asv.control.base import Controller, Event
from c3d_asv.control.cascade import CascadeController, CascadeParams
from c3d_asv.control.factory import CONTROLLER_NAMES, ControllerSettings, make_controller
from c3d_asv.control.lqr import KoopmanLQR, KoopmanLQRParams, LinearLiftedModel
from c3d_asv.control.navigation import PoseFilter, PoseFilterParams
from c3d_asv.control.oracle import OracleController, OracleModel, OracleParams
from c3d_asv.control.outer import LyapunovOuterLoop, OuterLoopParams
from c3d_asv.control.pid import PIDController, PIDParams
from c3d_asv.control.supervisor import (
    C3DSupervisor,
    DetectorCalibration,
    NominalTraining,
    SupervisorParams,
    nominal_model,
)

__all__ = [
    "CONTROLLER_NAMES",
    "C3DSupervisor",
    "CascadeController",
    "CascadeParams",
    "Controller",
    "ControllerSettings",
    "DetectorCalibration",
    "Event",
    "KoopmanLQR",
    "KoopmanLQRParams",
    "LinearLiftedModel",
    "LyapunovOuterLoop",
    "NominalTraining",
    "OracleController",
    "OracleModel",
    "OracleParams",
    "OuterLoopParams",
    "PIDController",
    "PIDParams",
    "PoseFilter",
    "PoseFilterParams",
    "SupervisorParams",
    "make_controller",
    "nominal_model",
]
