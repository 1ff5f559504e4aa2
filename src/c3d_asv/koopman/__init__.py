"""Koopman learning (paper section II.B.1): data sets, the deep Koopman representation,
fast numpy inference and linear baselines.

- :class:`TransitionSet`, :func:`collect`: ``(nu_k, a_k, nu_k+1)`` data, files, collection.
- :class:`DeepKoopman`, :class:`DKRParams`: the DKR with closed-form ``A, B, C`` (eqs. (3)-(13)),
  optionally with a learned monotone input map (Hammerstein form, ``B h(a)``) and the last
  commands in the lifted state (known input delay).
- :class:`MonotoneInputMap`: the per-thruster monotone map ``w = h(a)`` and its exact inverse.
- :class:`FastKoopman`: numpy-only lifting and step for the control loop.
- :class:`DMDc`, :class:`EDMDc`, :class:`EDMDcParams`: baselines with the same interface.
- :func:`prediction_rmse`, :func:`prediction_report`: multi-step open-loop errors;
  :func:`linear_input_floor`: the lowest error any model linear in the inputs can reach.
- :mod:`c3d_asv.koopman.plots`: :func:`~c3d_asv.koopman.plots.plot_predictions`,
  :func:`~c3d_asv.koopman.plots.plot_training`.
- :func:`load_model`: read any saved model.
"""

from c3d_asv.koopman.base import LiftedLinearModel
from c3d_asv.koopman.data import CSV_HEADER, TransitionSet, collect
from c3d_asv.koopman.dkr import DeepKoopman, DKRParams, TrainingHistory
from c3d_asv.koopman.fast import FastKoopman
from c3d_asv.koopman.input_map import MonotoneInputMap
from c3d_asv.koopman.io import load_model
from c3d_asv.koopman.linear import DMDc, EDMDc, EDMDcParams
from c3d_asv.koopman.metrics import linear_input_floor, prediction_report, prediction_rmse

__all__ = [
    "CSV_HEADER",
    "DKRParams",
    "DMDc",
    "DeepKoopman",
    "EDMDc",
    "EDMDcParams",
    "FastKoopman",
    "LiftedLinearModel",
    "MonotoneInputMap",
    "TrainingHistory",
    "TransitionSet",
    "collect",
    "linear_input_floor",
    "load_model",
    "prediction_report",
    "prediction_rmse",
]
