"""Exceptions of c3d-asv.

Every error a user can cause (a bad file, bad data, a bad argument) derives from
:class:`C3DInputError`, itself a :class:`ValueError`; the ``c3d`` command prints such errors
as one line and exits with code 2.
"""

from __future__ import annotations

__all__ = [
    "C3DInputError",
    "ScenarioError",
    "DataError",
    "ModelFileError",
    "DegenerateDataError",
    "DetectorInputError",
    "CommandError",
    "SimulationDivergedError",
    "ControllerFailedError",
    "NotFittedError",
    "RiccatiError",
]


class C3DInputError(ValueError):
    """Base class of errors caused by user input (files, data, arguments)."""


class ScenarioError(C3DInputError):
    """A scenario file or scenario value is invalid; the message names the field."""


class DataError(C3DInputError):
    """A data set (CSV, NPZ, bag) is missing, truncated or malformed."""


class ModelFileError(C3DInputError):
    """A model file cannot be loaded (corrupted, wrong version, unsafe content)."""


class DegenerateDataError(C3DInputError):
    """Training data do not satisfy the full-row-rank assumption of eqs. (12)-(13)."""


class DetectorInputError(C3DInputError):
    """A change point detector received a sample with the wrong shape or a non-finite value."""


class CommandError(C3DInputError):
    """A thruster command is not finite or has the wrong shape."""


class SimulationDivergedError(C3DInputError):
    """The plant's true state stopped being finite: a vessel whose mass, inertia and damping the
    physics step cannot integrate (a smaller ``[simulation] physics_dt_s`` helps), or a plant's bug."""


class ControllerFailedError(C3DInputError):
    """A controller's ``command`` or ``status`` raised during a simulated run (a controller of
    one's own that breaks its contract); the message names the controller, the time and the
    exception, which is chained as the cause."""


class NotFittedError(RuntimeError):
    """A learner was used before ``fit``."""


class RiccatiError(ArithmeticError):
    """The discrete algebraic Riccati equation has no stabilising solution."""
