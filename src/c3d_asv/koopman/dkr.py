"""The deep Koopman representation (DKR), paper section II.B.1, eqs. (3)-(13).

Lifting
    ``g(nu; theta) = [nu / s, f(nu; theta) - f(0; theta)]`` with ``f`` a small tanh MLP on
    the normalised input ``(nu - mean) / s``.

    * *The state is part of the lifted state* (``include_state=True``): then ``nu = C z`` holds
      exactly with ``C = [diag(s), 0]``, so eq. (13) attains ``L2 = 0``, ``C`` is perfectly
      conditioned, and the LQR's cost ``z^T C^T Q C z`` penalises exactly the velocity and
      nothing the network happens to encode. Without it, ``C = X G^+`` (eq. (13)) is used and
      its error ``L2`` enters the loss.
    * *Anchored at the origin*: subtracting ``f(0)`` makes ``g(0) = 0``, so the equilibrium
      ``nu = 0, a = 0`` of a vessel at rest stays an equilibrium of the lifted linear model
      and no constant-like feature (an uncontrollable mode at eigenvalue 1, fatal to the
      LQR's Riccati equation) can appear.
    * ``mean`` and ``s`` (per-component mean and standard deviation of the training
      velocities) are stored with the model.

Closed form inside every step
    For the current ``theta`` and the whole training batch, ``[A, B] = Gbar [G; U]^+``
    (eq. (12), solved through the normal equations with a tiny relative Tikhonov term
    ``ridge`` for numerical safety) and ``C`` by eq. (13). The lifted matrices are recomputed
    from fresh network outputs at every step (never accumulated across epochs), and the
    gradient flows through the closed form (variable projection).

Affine term (``affine=True``, a documented addition to eq. (3))
    ``z_{k+1} = A z_k + B a_k + d``, with ``d`` from the same closed form (a row of ones
    appended to ``U`` in eq. (12)). A vessel driven by zero-mean commands through a thrust
    curve that is stronger forward than reverse has a non-zero mean speed that no model
    linear in ``a`` through the origin can produce; without ``d`` the least squares bend
    ``A`` and ``B`` to explain that offset. The LQR gain depends only on ``A, B, C``; to the
    controller ``d`` is a constant disturbance, which its integrator rejects. ``affine=False``
    gives eq. (3) exactly.

Input map (``input_map="monotone"``, a documented extension of eq. (3): the Hammerstein form)
    ``g(nu_{k+1}) = A g(nu_k) + B h(a_k) (+ d)`` with ``h`` a learned, static, strictly
    increasing piecewise-linear map per thruster (:mod:`c3d_asv.koopman.input_map`). Every
    prediction of eq. (3) is linear in the commands; a thrust curve with almost no thrust
    near zero command and a weak reverse is not, and no lifting of ``nu`` can undo that.
    ``h`` is trained jointly with ``theta`` in the same step: the closed form of eq. (12) is
    computed with ``U`` replaced by ``h(U)`` (``[A, B] = Gbar [G; h(U)]^+``) and the gradient
    flows through it into ``h``'s slopes; the full-row-rank check applies to ``[G; h(U)]``.
    The controller plans in the virtual input ``w = h(a)`` (``A, B`` are linear in it) and
    sends ``a = h^{-1}(w)`` (:meth:`DeepKoopman.input_inverse`), saturated to
    :attr:`DeepKoopman.input_bounds`. ``input_map="linear"`` (``h`` the identity) gives the
    paper's eq. (3) exactly.

Input delay (``input_delay_steps = k > 0``, a documented extension of eq. (3))
    A transport delay of ``k`` control periods cannot be produced by any lifting of the
    current velocity alone. The lifted state then also carries the last ``k`` virtual inputs
    as an exact shift register (nothing learned):
    ``z_k = [g(nu_k); w_{k-1}; ...; w_{k-k}]`` with ``w = h(a)``, and

    .. math:: A = \\begin{bmatrix} A_g & A_w \\\\ 0 & S \\end{bmatrix}, \\quad
              B = \\begin{bmatrix} B_g \\\\ I \\\\ 0 \\end{bmatrix}, \\quad
              C = [C_g, 0],

    where ``S`` shifts each slot down by one and only ``[A_g, A_w, B_g, d_g]`` come from the
    closed form (eq. (12) with ``[G; W_past; h(U)]``, rows whose ``k`` past commands are not in
    the data, i.e. the first ``k`` of each segment, left out). Lifting then needs the recent
    commands: :meth:`DeepKoopman.lift_with_history`; :meth:`DeepKoopman.lift` serves only
    ``k = 0``. Set ``k = round(delay / control_dt)`` for a known transport delay.

Loss
    ``w L1 + (1 - w) L2`` exactly as eqs. (7)-(8) (in the compact forms (11)), *plus* a
    documented addition: ``rollout_weight`` times the mean squared, normalised velocity error
    of open-loop rollouts of ``rollout_horizon`` steps started from every training sample
    (``z_{j+1} = A z_j + B a_j`` from ``z_0 = g(nu_k)``, ``nu_hat = C z``). One-step least
    squares alone (the paper's ``L1``) fits the 0.1 s map; the control loop and the 10 s
    benchmark need the model to stay right over many steps, and measurement noise biases a
    one-step fit (errors in the regressors). Set ``rollout_weight=0`` for the paper's loss alone.

Training
    Full batch Adam, early stopping on held-out data (the last ``val_fraction`` of each
    segment, in time order): every ``eval_every`` epochs, ``A, B, C`` fitted on the training
    part are rolled out on the validation part; the best ``theta`` is kept and training
    stops after ``patience`` epochs without improvement, at ``epochs``, or at ``max_wall_s``.
    The final ``A, B, C`` are the closed form on all given data with the best ``theta``.
    Deterministic for a seed (float64, one thread, full batch).
"""

from __future__ import annotations

import math
import os
import pickle
import re
import time
import warnings
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from c3d_asv.errors import C3DInputError, DegenerateDataError, ModelFileError
from c3d_asv.io import atomic_write
from c3d_asv.koopman.base import (
    MAX_INPUT_DELAY_STEPS,
    PredictorMixin,
    append_history,
    as_nu,
    check_lifted_rank,
    check_training_data,
    history_rows,
)
from c3d_asv.koopman.data import TransitionSet
from c3d_asv.koopman.input_map import MonotoneInputMap, TorchInputMap

__all__ = ["DKRParams", "DeepKoopman", "TrainingHistory"]

_FORMAT = "c3d-dkr-1"


#: Largest weight or matrix entry a model file may hold: a trained model's are of order 1-100;
#: 1e30 overflowed every prediction (warnings on stderr, inf in the report).
_MAX_ENTRY = 1e9


def _tensors(payload: dict, prefix: str = ""):
    """Every tensor in a model file's ``payload``, with its dotted key (``state_dict.scale``)."""
    if not isinstance(payload, dict):
        return
    for key, value in payload.items():
        name = f"{prefix}{key}"
        if isinstance(value, torch.Tensor):
            yield name, value
        elif isinstance(value, dict):
            yield from _tensors(value, prefix=f"{name}.")


def _one_line(exc: BaseException) -> str:
    """``Type: first line`` of an exception (torch's messages span many lines)."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    line = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    return f"{type(exc).__name__}: {line[:200]}"


_ACTIVATIONS = ("tanh", "elu", "softplus")
_INPUT_MAPS = ("linear", "monotone")


@dataclass(frozen=True)
class DKRParams:
    """Hyper-parameters of :class:`DeepKoopman`.

    Parameters
    ----------
    hidden : tuple of int
        Widths of the MLP's hidden layers.
    n_lift : int
        Number of learned features; the lifted dimension is ``r = n_lift + 3`` with
        ``include_state`` (else ``n_lift``).
    include_state : bool
        Put ``nu / s`` itself into the lifted state (see the module docstring).
    activation : str
        ``"tanh"``, ``"elu"`` or ``"softplus"``.
    w : float
        Weight ``w`` of ``L1`` against ``L2`` in eq. (7), in (0, 1).
    rollout_weight : float
        Weight of the multi-step rollout loss (the documented addition; 0 disables it).
    rollout_horizon : int
        Length of the training rollouts, steps.
    lr : float
        Adam learning rate.
    weight_decay : float
        Adam weight decay.
    epochs : int
        Maximum number of full-batch epochs of :meth:`DeepKoopman.fit`.
    retrain_epochs : int
        Maximum number of epochs of :meth:`DeepKoopman.retrain` (warm start).
    patience : int
        Early stopping: epochs without validation improvement before stopping.
    eval_every : int
        Validation period, epochs.
    val_fraction : float
        Share of each segment (its end, in time) held out for early stopping.
    val_horizon : int
        Rollout length of the validation metric, steps.
    ridge : float
        Relative Tikhonov term in the closed-form eq. (12).
    affine : bool
        Add a constant term ``d`` to eq. (3), ``z' = A z + B a + d``, fitted in the same closed
        form (a row of ones appended to ``U``; see the module docstring).
    input_map : str
        ``"linear"`` (eq. (3): ``B a``) or ``"monotone"`` (the Hammerstein extension ``B h(a)``
        with a learned, strictly increasing piecewise-linear ``h`` per thruster; see the
        module docstring).
    input_segments : int
        Number of segments of ``h``'s uniform knot grid on [-1, 1] (even; ``"monotone"`` only).
    input_lr : float
        Adam learning rate of ``h``'s log-slopes (``"monotone"`` only).
    input_delay_steps : int
        Number ``k`` of past commands carried in the lifted state as a shift register
        (see the module docstring); 0 (default) is the paper's lifted state.
    grad_clip : float
        Maximum gradient norm (guards against exploding rollouts).
    max_wall_s : float or None
        Wall-clock limit of :meth:`fit`, s.
    num_threads : int
        Torch intra-op threads during training (restored afterwards).
    seed : int
        Seed of the weight initialisation.
    """

    hidden: tuple[int, ...] = (32, 32)
    n_lift: int = 8
    include_state: bool = True
    activation: str = "tanh"
    w: float = 0.5
    rollout_weight: float = 1.0
    rollout_horizon: int = 30
    lr: float = 3e-3
    weight_decay: float = 0.0
    epochs: int = 300
    retrain_epochs: int = 100
    patience: int = 60
    eval_every: int = 5
    val_fraction: float = 0.2
    val_horizon: int = 50
    ridge: float = 1e-8
    affine: bool = True
    input_map: str = "linear"
    input_segments: int = 16
    input_lr: float = 3e-2
    input_delay_steps: int = 0
    grad_clip: float = 10.0
    max_wall_s: float | None = None
    num_threads: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        hidden = tuple(self.hidden)
        if not hidden or not all(isinstance(h, int) and 1 <= h <= 1024 for h in hidden):
            raise C3DInputError(f"DKRParams.hidden must be a non-empty tuple of widths in [1, 1024], got {self.hidden!r}")
        object.__setattr__(self, "hidden", hidden)

        def pos_int(name: str, low: int = 1) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise C3DInputError(f"DKRParams.{name} must be an integer >= {low}, got {v!r}")

        for name in ("epochs", "patience", "eval_every", "rollout_horizon", "val_horizon", "num_threads"):
            pos_int(name)
        pos_int("n_lift", 0 if self.include_state else 1)
        pos_int("retrain_epochs", 0)
        pos_int("seed", 0)
        if self.activation not in _ACTIVATIONS:
            raise C3DInputError(f"DKRParams.activation must be one of {_ACTIVATIONS}, got {self.activation!r}")
        for name in ("w", "val_fraction"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise C3DInputError(f"DKRParams.{name} must be a number, got {v!r}")
        if not (0.0 < self.w < 1.0):
            raise C3DInputError(f"DKRParams.w must be in (0, 1) (eq. (7)), got {self.w!r}")
        if not (0.0 < self.val_fraction < 0.9):
            raise C3DInputError(f"DKRParams.val_fraction must be in (0, 0.9), got {self.val_fraction!r}")
        for name in ("rollout_weight", "weight_decay", "ridge"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise C3DInputError(f"DKRParams.{name} must be a finite number >= 0, got {v!r}")
        if self.input_map not in _INPUT_MAPS:
            raise C3DInputError(f"DKRParams.input_map must be one of {_INPUT_MAPS}, got {self.input_map!r}")
        v = self.input_segments
        if isinstance(v, bool) or not isinstance(v, int) or v < 2 or v % 2 or v > 256:
            raise C3DInputError(f"DKRParams.input_segments must be an even integer in [2, 256], got {v!r}")
        v = self.input_delay_steps
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= MAX_INPUT_DELAY_STEPS:
            raise C3DInputError(f"DKRParams.input_delay_steps must be an integer in [0, {MAX_INPUT_DELAY_STEPS}], "
                                f"got {v!r}")
        for name in ("lr", "grad_clip", "input_lr"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise C3DInputError(f"DKRParams.{name} must be a positive number, got {v!r}")
        if self.max_wall_s is not None and not (self.max_wall_s > 0):
            raise C3DInputError(f"DKRParams.max_wall_s must be positive or None, got {self.max_wall_s!r}")
        if not isinstance(self.affine, bool):
            raise C3DInputError(f"DKRParams.affine must be a bool, got {self.affine!r}")
        if not isinstance(self.include_state, bool):
            raise C3DInputError(f"DKRParams.include_state must be a bool, got {self.include_state!r}")

    @property
    def r(self) -> int:
        """Lifted dimension (learned features, the state if included, the past commands)."""
        return self.n_lift + (3 if self.include_state else 0) + 2 * self.input_delay_steps

    @property
    def r_g(self) -> int:
        """Dimension of ``g(nu)`` alone (without the past commands)."""
        return self.n_lift + (3 if self.include_state else 0)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (for model files)."""
        d = asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "DKRParams":
        """Inverse of :meth:`to_dict`; unknown keys are rejected."""
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise C3DInputError(f"unknown DKRParams fields: {sorted(unknown)}")
        d = dict(d)
        if "hidden" in d:
            d["hidden"] = tuple(int(h) for h in d["hidden"])
        return cls(**d)


@dataclass(frozen=True)
class TrainingHistory:
    """What happened during :meth:`DeepKoopman.fit` or :meth:`DeepKoopman.retrain`.

    Attributes
    ----------
    train_loss : tuple of float
        Total loss per epoch.
    l1 : tuple of float
        ``L1`` (eq. (8)) per epoch.
    val_epochs, val_loss : tuple
        Epochs at which the validation rollout error (normalised MSE) was measured, and it.
    best_epoch : int
        Epoch whose ``theta`` was kept.
    stopped : str
        ``"patience"``, ``"epochs"`` or ``"wall"``.
    wall_s : float
        Training wall-clock time, s.
    """

    train_loss: tuple[float, ...]
    l1: tuple[float, ...]
    val_epochs: tuple[int, ...]
    val_loss: tuple[float, ...]
    best_epoch: int
    stopped: str
    wall_s: float


class _Lifting(torch.nn.Module):
    def __init__(self, params: DKRParams) -> None:
        super().__init__()
        act = {"tanh": torch.nn.Tanh, "elu": torch.nn.ELU, "softplus": torch.nn.Softplus}[params.activation]
        layers: list[torch.nn.Module] = []
        width = 3
        if params.n_lift:  # no network at all without learned features
            for h in params.hidden:
                layers += [torch.nn.Linear(width, h), act()]
                width = h
            layers.append(torch.nn.Linear(width, params.n_lift))
        self.net = torch.nn.Sequential(*layers)
        self.include_state = params.include_state
        self.n_lift = params.n_lift
        self.register_buffer("mean", torch.zeros(3, dtype=torch.float64))
        self.register_buffer("scale", torch.ones(3, dtype=torch.float64))
        self.input_map = TorchInputMap(n_segments=params.input_segments) if params.input_map == "monotone" else None

    def inputs(self, a: torch.Tensor) -> torch.Tensor:
        """``h(a)`` (N, 2): the learned input map, or ``a`` itself for the linear form."""
        return a if self.input_map is None else self.input_map(a)

    def forward(self, nu: torch.Tensor) -> torch.Tensor:
        x = nu / self.scale
        parts = [x] if self.include_state else []
        if self.n_lift:
            xin = torch.cat([(nu - self.mean) / self.scale, (-self.mean / self.scale)[None, :]], dim=0)
            f = self.net(xin)
            parts.append(f[:-1] - f[-1:])
        return torch.cat(parts, dim=1)


def _apply_map(imap: MonotoneInputMap | None, a: np.ndarray) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.shape[-1:] != (2,):
        raise C3DInputError(f"commands must have shape (..., 2), got {arr.shape}")
    return arr.copy() if imap is None else imap(arr)


def _apply_inverse(imap: MonotoneInputMap | None, w: np.ndarray) -> np.ndarray:
    arr = np.asarray(w, dtype=float)
    if arr.shape[-1:] != (2,):
        raise C3DInputError(f"virtual inputs must have shape (..., 2), got {arr.shape}")
    return np.clip(arr, -1.0, 1.0) if imap is None else imap.inverse(arr)


def _map_bounds(imap: MonotoneInputMap | None) -> tuple[np.ndarray, np.ndarray]:
    return (-np.ones(2), np.ones(2)) if imap is None else imap.bounds


def _closed_form(g: torch.Tensor, g_next: torch.Tensor, u: torch.Tensor, ridge: float,
                 affine: bool, weights: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``[A, B, d] = Gbar [G; U; 1]^+`` (eq. (12), with the optional affine row).

    ``weights`` (N,), optional: row weights of a weighted least-squares version of eq. (12)
    (:meth:`DeepKoopman.refit`).
    """
    parts = [g, u] + ([torch.ones(g.shape[0], 1, dtype=g.dtype)] if affine else [])
    v = torch.cat(parts, dim=1)
    vw = v if weights is None else v * weights[:, None]
    gram = vw.T @ v
    lam = ridge * torch.trace(gram) / gram.shape[0]
    k = torch.linalg.solve(gram + lam * torch.eye(gram.shape[0], dtype=gram.dtype), vw.T @ g_next)
    r, m = g.shape[1], u.shape[1]
    d = k[r + m] if affine else torch.zeros(g_next.shape[1], dtype=g.dtype)
    return k[:r].T, k[r:r + m].T, d


def _assemble(a_top: torch.Tensor, b_top: torch.Tensor, d_top: torch.Tensor,
              delay: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Full ``A, B, d`` from the regressed rows and the exact shift register of ``delay`` slots."""
    if delay == 0:
        return a_top, b_top, d_top
    r_g = a_top.shape[0]
    r = r_g + 2 * delay
    dt = a_top.dtype
    eye = torch.eye(2, dtype=dt)
    rows_a = [a_top]
    shift = torch.zeros(2 * delay, r, dtype=dt)
    for j in range(1, delay):  # slot j+1 <- slot j
        shift[2 * j:2 * j + 2, r_g + 2 * (j - 1):r_g + 2 * j] = eye
    rows_a.append(shift)
    b_low = torch.zeros(2 * delay, 2, dtype=dt)
    b_low[:2] = eye  # slot 1 <- w_k
    return (torch.cat(rows_a, dim=0), torch.cat([b_top, b_low], dim=0),
            torch.cat([d_top, torch.zeros(2 * delay, dtype=dt)]))


def _closed_form_c(x: torch.Tensor, g: torch.Tensor, ridge: float) -> torch.Tensor:
    """``C = X G^+`` (eq. (13)) through the normal equations with a tiny relative ridge."""
    gram = g.T @ g
    lam = max(ridge, 1e-12) * torch.trace(gram) / gram.shape[0]
    return torch.linalg.solve(gram + lam * torch.eye(gram.shape[0], dtype=gram.dtype), g.T @ x).T


def _windows(segments: list[tuple[int, int]], horizon: int) -> tuple[np.ndarray, int]:
    """Start rows of every full window of ``horizon`` steps (shortened to the longest segment)."""
    if not segments:
        return np.zeros(0, dtype=np.int64), 0
    longest = max(e - s for s, e in segments)
    h = min(horizon, longest)
    starts = [np.arange(s, e - h + 1) for s, e in segments if e - s >= h]
    return (np.concatenate(starts).astype(np.int64) if starts else np.zeros(0, dtype=np.int64)), h


@dataclass
class _Fit:
    """One evaluation of the lifting and the closed form on a batch."""

    g: torch.Tensor  # (N, r_g) g(nu) of every row
    w_all: torch.Tensor  # (N, 2) h(a) of every row
    past: torch.Tensor | None  # (N, 2 delay) past virtual inputs, or None
    z: torch.Tensor  # (Nv, r) lifted states of the regression rows
    gn: torch.Tensor  # (Nv, r_g) g(nu_next) of the regression rows
    w: torch.Tensor  # (Nv, 2) h(a) of the regression rows
    top: tuple  # (A_top (r_g, r), B_top (r_g, 2), d_top (r_g,)) from eq. (12)
    c_g: torch.Tensor  # (3, r_g) output matrix on g


class _Batch:
    """Tensors of one data set for training.

    With ``delay > 0`` only rows whose ``delay`` past commands lie in the same segment enter
    the regression (``rows``), and rollouts start only there. ``hist_all`` (N, delay) holds the
    rows of every row's past commands, most recent first, with ``N`` (a zero pad row) where
    they precede the segment.
    """

    def __init__(self, data: TransitionSet, horizon: int, delay: int = 0) -> None:
        self.nu = torch.tensor(np.array(data.nu), dtype=torch.float64)
        self.nu_next = torch.tensor(np.array(data.nu_next), dtype=torch.float64)
        self.a = torch.tensor(np.array(data.a), dtype=torch.float64)
        segments = data.segments()
        n = len(data)
        self.delay = delay
        if delay:
            hist = history_rows(segments, n, delay)
            rows = np.flatnonzero((hist >= 0).all(axis=1))
            self.rows = torch.as_tensor(rows)
            self.hist_all = torch.as_tensor(np.where(hist >= 0, hist, n))
        else:
            rows = np.arange(n)
            self.rows = None
            self.hist_all = None
        self.n_rows = len(rows)
        starts, h = _windows(segments, horizon)
        if delay and starts.size:
            starts = starts[np.isin(starts, rows)]
        self.h = h
        if h > 0 and starts.size:
            idx = starts[:, None] + np.arange(h)[None, :]
            self.starts = torch.as_tensor(starts)  # data rows (with their past commands when delay > 0)
            self.win_idx = torch.as_tensor(idx)  # (M, h) rows of the inputs
            self.win_nu = self.nu_next[self.win_idx]  # (M, h, 3)
        else:
            self.starts = None


class DeepKoopman(PredictorMixin):
    """Deep Koopman representation ``{g(.; theta), A, B, C}`` (eq. (5)), scikit-learn style.

    Parameters
    ----------
    params : DKRParams, optional
        Hyper-parameters.

    Examples
    --------
    >>> import numpy as np
    >>> from c3d_asv.koopman import DeepKoopman, DKRParams, collect
    >>> from c3d_asv.koopman.toys import LinearToy
    >>> data = collect(LinearToy(), np.random.default_rng(0).uniform(-1, 1, (300, 2)), seed=0)
    >>> m = DeepKoopman(DKRParams(hidden=(8,), n_lift=2, epochs=20)).fit(data)
    >>> m.A.shape, m.B.shape, m.C.shape, m.predict(np.zeros(3), np.zeros((5, 2))).shape
    ((5, 5), (5, 2), (3, 5), (5, 3))
    """

    name = "dkr"

    def __init__(self, params: DKRParams | None = None) -> None:
        self.params = params if params is not None else DKRParams()
        if not isinstance(self.params, DKRParams):
            raise C3DInputError(f"params must be DKRParams, got {type(self.params).__name__}")
        self._net: _Lifting | None = None
        self._A = self._B = self._C = self._d = None
        self._imap: MonotoneInputMap | None = None
        self.history: TrainingHistory | None = None
        self.meta: dict[str, Any] = {}

    # ------------------------------------------------------------------ matrices (A, B, C, d: PredictorMixin)
    @property
    def r(self) -> int:
        """Lifted dimension."""
        return self.params.r

    @property
    def normalisation(self) -> tuple[np.ndarray, np.ndarray]:
        """``(mean, s)`` of the velocity normalisation, (3,) each."""
        self._require_fitted()
        return self._net.mean.numpy().copy(), self._net.scale.numpy().copy()

    # ------------------------------------------------------------------ lifting
    @property
    def input_delay_steps(self) -> int:
        """Number of past commands carried in the lifted state (0: ``z = g(nu)``)."""
        return self.params.input_delay_steps

    def lift(self, nu: np.ndarray) -> np.ndarray:
        """``g(nu; theta)``: (3,) -> (r,) or (N, 3) -> (N, r) (PyTorch, float64).

        Raises
        ------
        C3DInputError
            If the lifted state also holds past commands (``input_delay_steps > 0``): use
            :meth:`lift_with_history`.
        """
        self._require_fitted()
        if self.params.input_delay_steps:
            raise C3DInputError(
                f"this DKR carries the last {self.params.input_delay_steps} commands in its lifted state;"
                " use lift_with_history(nu, past_actions)")
        return self._lift_g(nu)

    def _lift_g(self, nu: np.ndarray) -> np.ndarray:
        arr, single = as_nu(nu)
        with torch.no_grad():
            z = self._net(torch.tensor(np.array(arr, dtype=float))).numpy()
        return z[0] if single else z

    def lift_with_history(self, nu: np.ndarray, past_actions: np.ndarray) -> np.ndarray:
        """``z = [g(nu); h(a_{t-1}); ...; h(a_{t-k})]`` (see the module docstring).

        Parameters
        ----------
        nu : numpy.ndarray
            (3,) or (N, 3) velocity ``(u, v, r)`` at time t.
        past_actions : numpy.ndarray
            (k, 2) or (N, k, 2) the last ``k = input_delay_steps`` commands **in time order**
            (the last row is ``a_{t-1}``, the command of the previous period).

        Returns
        -------
        numpy.ndarray
            (r,) or (N, r).
        """
        self._require_fitted()
        return append_history(self._lift_g(nu), past_actions, self.params.input_delay_steps, self._inputs)

    # ------------------------------------------------------------------ input map
    def input_map(self, a: np.ndarray) -> np.ndarray:
        """Virtual input ``w = h(a)`` for commands ``a`` (..., 2) (the identity for ``"linear"``)."""
        self._require_fitted()
        return _apply_map(self._imap, a)

    def input_inverse(self, w: np.ndarray) -> np.ndarray:
        """Commands ``a = h^{-1}(w)`` (..., 2), exact inverse of :meth:`input_map`, in [-1, 1]."""
        self._require_fitted()
        return _apply_inverse(self._imap, w)

    @property
    def input_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(w_min, w_max)``, (2,) each: the virtual inputs of commands -1 and +1."""
        self._require_fitted()
        return _map_bounds(self._imap)

    def _inputs(self, a: np.ndarray) -> np.ndarray:
        return a if self._imap is None else self._imap(a)

    def to_fast(self):
        """The numpy-only copy for the control loop (:class:`~c3d_asv.koopman.fast.FastKoopman`)."""
        from c3d_asv.koopman.fast import FastKoopman

        self._require_fitted()
        linears = [m for m in self._net.net if isinstance(m, torch.nn.Linear)]
        weights = [lin.weight.detach().numpy().copy() for lin in linears]
        biases = [lin.bias.detach().numpy().copy() for lin in linears]
        mean, scale = self.normalisation
        return FastKoopman.from_mlp(weights=weights, biases=biases, activation=self.params.activation,
                                    mean=mean, scale=scale, include_state=self.params.include_state,
                                    A=self._A, B=self._B, C=self._C, d=self._d,
                                    input_knots=None if self._imap is None else self._imap.knots,
                                    input_values=None if self._imap is None else self._imap.values,
                                    input_delay_steps=self.params.input_delay_steps)

    # ------------------------------------------------------------------ training
    def fit(self, data: TransitionSet, *, progress: bool = False) -> "DeepKoopman":
        """Train ``theta`` and compute ``A, B, C`` on ``data`` (eqs. (7)-(13)); returns ``self``.

        Raises
        ------
        DegenerateDataError
            If the data violate the full-row-rank assumption (too few samples, a thruster
            that never moved, constant velocities, or dependent lifted features).
        """
        data = self._check_data(data)
        torch.manual_seed(self.params.seed)
        net = _Lifting(self.params).double()
        mean = np.mean(data.nu, axis=0)
        scale = np.std(data.nu, axis=0)
        scale = np.where(scale > 1e-9, scale, 1.0)
        net.mean.copy_(torch.as_tensor(mean))
        net.scale.copy_(torch.as_tensor(scale))
        self._train(net, data, epochs=self.params.epochs, max_wall_s=self.params.max_wall_s, progress=progress)
        return self

    def retrain(self, data: TransitionSet, *, max_wall_s: float | None = None,
                progress: bool = False) -> "DeepKoopman":
        """Warm-start retraining from the current ``theta`` on new data (Algorithm 1).

        The normalisation is kept (the weights are expressed in it); at most
        ``params.retrain_epochs`` epochs with early stopping, or ``max_wall_s`` seconds.
        Returns a **new** model; ``self`` is not modified.
        """
        self._require_fitted()
        data = self._check_data(data)
        new = DeepKoopman(self.params)
        net = _Lifting(self.params).double()
        net.load_state_dict(self._net.state_dict())
        new._train(net, data, epochs=self.params.retrain_epochs, max_wall_s=max_wall_s, progress=progress)
        new.meta["warm_start"] = True
        return new

    def refit(self, data: TransitionSet, *, prior: TransitionSet | None = None,
              prior_weight: float = 0.0) -> "DeepKoopman":
        """Closed-form adaptation: eq. (12) again on new data, the lifting and input map kept.

        The network ``theta`` and the input map ``h`` stay as they are; only
        ``[A_g, A_w, B_g, d_g]`` are recomputed, by the weighted least squares

        .. math:: \\min_K \\sum_{new} \\|g(\\nu_{k+1}) - K v_k\\|^2
                  + \\beta \\sum_{prior} \\|g(\\nu_{k+1}) - K v_k\\|^2,
                  \\qquad v_k = [z_k; h(a_k); 1],

        with :math:`\\beta` such that the prior rows weigh ``prior_weight`` times the new rows
        in total (``beta = prior_weight * n_new / n_prior``). A change of the vessel's thrusters
        (efficiency, direction) or of its mass and inertia keeps the velocity dynamics linear in
        the same features with other coefficients (:math:`\\dot\\nu = M^{-1}(\\tau(a) - D(\\nu)\\nu)`
        with a new :math:`M` or :math:`\\tau`), which is exactly what this re-estimates; the prior
        (e.g. the nominal data) keeps the coefficients the new data do not determine. It takes
        milliseconds and needs far fewer samples than training the network.

        Parameters
        ----------
        data : TransitionSet
            New transitions.
        prior : TransitionSet, optional
            Earlier transitions (the nominal data), weighted by ``prior_weight``.
        prior_weight : float
            Total weight of ``prior`` relative to ``data``, >= 0.

        Returns
        -------
        DeepKoopman
            A **new** model; ``self`` is not modified.
        """
        self._require_fitted()
        data = self._check_data(data)
        if isinstance(prior_weight, bool) or not isinstance(prior_weight, (int, float)) or not (
                0.0 <= prior_weight < math.inf):
            raise C3DInputError(f"prior_weight: must be a finite number >= 0, got {prior_weight!r}")
        new = DeepKoopman(self.params)
        net = _Lifting(self.params).double()
        net.load_state_dict(self._net.state_dict())
        new._net = net
        weights = None
        combined = data
        if prior is not None and len(prior) and prior_weight > 0.0:
            if not isinstance(prior, TransitionSet):
                raise C3DInputError(f"prior: expected a TransitionSet, got {type(prior).__name__}")
            combined = TransitionSet.concat([data, prior])
            beta = prior_weight * len(data) / len(prior)
            weights = np.concatenate([np.ones(len(data)), np.full(len(prior), beta)])
        new._finalise(combined, weights=weights)
        new.history = self.history
        new.meta = dict(self.meta)
        new.meta.update({"refit": True, "n_transitions": len(data), "prior_weight": float(prior_weight)})
        return new

    def _check_data(self, data: TransitionSet) -> TransitionSet:
        if not isinstance(data, TransitionSet):
            raise C3DInputError(f"fit takes a TransitionSet, got {type(data).__name__}")
        check_training_data(data.nu, data.a, r=self.params.r)
        return data

    def _train(self, net: _Lifting, data: TransitionSet, *, epochs: int, max_wall_s: float | None,
               progress: bool) -> None:
        p = self.params
        old_threads = torch.get_num_threads()
        torch.set_num_threads(p.num_threads)
        t0 = time.perf_counter()
        try:
            train_set, val_set = data.split(fraction=1.0 - p.val_fraction)
            if len(train_set) < p.r + 3 or len(val_set) < 2:
                train_set, val_set = data, None
            tr = _Batch(train_set, p.rollout_horizon, p.input_delay_steps)
            va = _Batch(val_set, p.val_horizon, p.input_delay_steps) if val_set is not None else None
            if val_set is not None and tr.n_rows < p.r + 3:
                tr, va = _Batch(data, p.rollout_horizon, p.input_delay_steps), None
            if va is not None and va.starts is None:
                va = None
            groups = []
            if p.n_lift:
                groups.append({"params": list(net.net.parameters()), "lr": p.lr, "weight_decay": p.weight_decay})
            if net.input_map is not None:
                groups.append({"params": list(net.input_map.parameters()), "lr": p.input_lr, "weight_decay": 0.0})
            if not groups:  # nothing to learn (no features, linear inputs): the closed form alone
                epochs = 0
            opt = torch.optim.Adam(groups) if groups else None
            inv_scale = 1.0 / net.scale
            best_state = {k: v.clone() for k, v in net.state_dict().items()}
            best_val, best_epoch, since_best = math.inf, 0, 0
            losses: list[float] = []
            l1s: list[float] = []
            val_epochs: list[int] = []
            val_losses: list[float] = []
            stopped = "epochs"
            bar = None
            if progress:
                from tqdm import tqdm

                bar = tqdm(total=epochs, desc="DKR training", unit="epoch", leave=False)
            for epoch in range(epochs):
                opt.zero_grad(set_to_none=True)
                loss, l1 = self._loss(net, tr, inv_scale)
                if not torch.isfinite(loss):
                    raise DegenerateDataError(
                        "DKR training diverged (non-finite loss); the data may be degenerate or the learning"
                        " rate too high"
                    )
                loss.backward()
                torch.nn.utils.clip_grad_norm_(net.parameters(), p.grad_clip)
                opt.step()
                losses.append(float(loss.detach()))
                l1s.append(float(l1.detach()))
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{float(loss):.3g}", val=f"{best_val:.3g}")
                last = epoch == epochs - 1
                out_of_time = max_wall_s is not None and time.perf_counter() - t0 > max_wall_s
                if (epoch + 1) % p.eval_every == 0 or last or out_of_time:
                    score = self._validate(net, tr, va, inv_scale) if va is not None else float(loss.detach())
                    val_epochs.append(epoch + 1)
                    val_losses.append(score)
                    if score < best_val:
                        best_val, best_epoch, since_best = score, epoch + 1, 0
                        best_state = {k: v.clone() for k, v in net.state_dict().items()}
                    else:
                        since_best += p.eval_every
                    if since_best >= p.patience:
                        stopped = "patience"
                        break
                if out_of_time:
                    stopped = "wall"
                    break
            if bar is not None:
                bar.close()
            if epochs == 0:
                val_epochs.append(0)
                val_losses.append(self._validate(net, tr, va, inv_scale) if va is not None else math.nan)
            net.load_state_dict(best_state)
            self._net = net
            self._finalise(data)
            self.history = TrainingHistory(train_loss=tuple(losses), l1=tuple(l1s), val_epochs=tuple(val_epochs),
                                           val_loss=tuple(val_losses), best_epoch=best_epoch, stopped=stopped,
                                           wall_s=time.perf_counter() - t0)
            self.meta.update({"n_transitions": len(data), "dt": data.dt, "best_val": best_val,
                              "epochs_run": len(losses), "stopped": stopped})
        finally:
            torch.set_num_threads(old_threads)

    def _matrices(self, net: _Lifting, b: _Batch, weights: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
        p = self.params
        g = net(b.nu)
        gn = net(b.nu_next)
        w_all = net.inputs(b.a)  # h(U): eq. (12) with the learned input map (the identity for "linear")
        past = self._past(w_all, b)
        if b.rows is None:
            z, gn_r, w = g, gn, w_all
        else:
            z, gn_r, w = torch.cat([g[b.rows], past[b.rows]], dim=1), gn[b.rows], w_all[b.rows]
            if weights is not None:
                weights = weights[b.rows]
        top = _closed_form(z, gn_r, w, p.ridge, p.affine, weights)
        if p.include_state:
            c_g = torch.cat([torch.diag(net.scale), torch.zeros(3, p.r_g - 3, dtype=torch.float64)], dim=1)
        else:
            c_g = _closed_form_c(b.nu if b.rows is None else b.nu[b.rows], z[:, :p.r_g], p.ridge)
        return _Fit(g=g, w_all=w_all, past=past, z=z, gn=gn_r, w=w, top=top, c_g=c_g)

    @staticmethod
    def _past(w_all: torch.Tensor, b: _Batch) -> torch.Tensor | None:
        """(N, 2 delay) past virtual inputs of every row, most recent first (zeros before a segment)."""
        if b.hist_all is None:
            return None
        padded = torch.cat([w_all, torch.zeros(1, 2, dtype=w_all.dtype)], dim=0)
        return padded[b.hist_all].reshape(w_all.shape[0], 2 * b.delay)

    def _rollout_loss(self, fit: "_Fit", b: _Batch, inv_scale) -> torch.Tensor:
        """Mean squared normalised velocity error of the training rollouts.

        Along a rollout from data the shift-register slots of ``z`` hold exactly the recorded
        past inputs, so only ``g`` is propagated: ``g' = A_g g + [A_w, B_g] [w_past; w] + d_g``
        (identical to the full ``z' = A z + B w + d``, at a fraction of the cost).
        """
        a_top, b_top, d_top = fit.top
        r_g = fit.g.shape[1]
        a_g = a_top[:, :r_g]
        drive = fit.w_all @ b_top.T + d_top
        if fit.past is not None:
            drive = drive + fit.past @ a_top[:, r_g:].T
        z = fit.g[b.starts]
        win_drive = drive[b.win_idx]
        total = torch.zeros((), dtype=torch.float64)
        for j in range(b.h):
            z = z @ a_g.T + win_drive[:, j, :]
            err = (z @ fit.c_g.T - b.win_nu[:, j, :]) * inv_scale
            total = total + (err * err).mean()
        return total / b.h

    def _loss(self, net: _Lifting, b: _Batch, inv_scale) -> tuple[torch.Tensor, ...]:
        p = self.params
        fit = self._matrices(net, b)
        z, gn, w, (a_top, b_top, d_top) = fit.z, fit.gn, fit.w, fit.top
        c_m = fit.c_g
        n = z.shape[0]
        resid1 = gn - (z @ a_top.T + w @ b_top.T + d_top)  # the shift register rows are exact
        l1 = (resid1 * resid1).sum() / n  # eq. (11), first line
        if p.include_state:
            l2 = torch.zeros((), dtype=torch.float64)  # exact by construction, C = [diag(s), 0]
        else:
            resid2 = ((b.nu if b.rows is None else b.nu[b.rows]) - z[:, :p.r_g] @ c_m.T) * inv_scale
            l2 = (resid2 * resid2).sum() / n  # eq. (11), second line (normalised units)
        loss = p.w * l1 + (1.0 - p.w) * l2
        if p.rollout_weight > 0 and b.starts is not None:
            loss = loss + p.rollout_weight * self._rollout_loss(fit, b, inv_scale)
        return loss, l1

    def _validate(self, net: _Lifting, tr: _Batch, va: _Batch, inv_scale) -> float:
        with torch.no_grad():
            fit = self._matrices(net, tr)
            g = net(va.nu)
            w_all = net.inputs(va.a)
            val = _Fit(g=g, w_all=w_all, past=self._past(w_all, va), z=g, gn=g, w=w_all, top=fit.top, c_g=fit.c_g)
            return float(self._rollout_loss(val, va, inv_scale))

    def _finalise(self, data: TransitionSet, weights: np.ndarray | None = None) -> None:
        b = _Batch(data, 1, self.params.input_delay_steps)
        if b.n_rows < self.params.r + 3:
            raise DegenerateDataError(
                f"DKR: only {b.n_rows} transitions have their {self.params.input_delay_steps} past commands in"
                " the data; too few for eq. (12)")
        p = self.params
        with torch.no_grad():
            wt = None if weights is None else torch.as_tensor(np.asarray(weights, dtype=np.float64))
            fit = self._matrices(self._net, b, wt)
            a_m, b_m, d_m = _assemble(*fit.top, p.input_delay_steps)
            c_m = torch.cat([fit.c_g, torch.zeros(3, p.r - p.r_g, dtype=torch.float64)], dim=1)
        check_lifted_rank(fit.z.numpy(), fit.w.numpy(), affine=p.affine, what="DKR lifted training data")
        self._imap = self._net.input_map.to_numpy() if self._net.input_map is not None else None
        self._A, self._B, self._C = a_m.numpy().copy(), b_m.numpy().copy(), c_m.numpy().copy()
        self._d = d_m.numpy().copy()
        if not (np.isfinite(self._A).all() and np.isfinite(self._B).all() and np.isfinite(self._C).all()):
            raise DegenerateDataError("DKR closed-form A, B, C are not finite; the data are degenerate")

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> Path:
        """Write weights, ``A, B, C``, normalisation, parameters and metadata atomically.

        The file is a ``torch.save`` archive of tensors and plain Python data only, readable
        with ``torch.load(..., weights_only=True)``.
        """
        self._require_fitted()
        path = Path(path)
        h = self.history
        payload = {
            "format": _FORMAT,
            "params": self.params.to_dict(),
            "state_dict": {k: v.detach().clone() for k, v in self._net.state_dict().items()},
            "A": torch.as_tensor(self._A), "B": torch.as_tensor(self._B), "C": torch.as_tensor(self._C),
            "d": torch.as_tensor(self._d),
            "meta": {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in self.meta.items()},
            "history": None if h is None else {
                "train_loss": list(h.train_loss), "l1": list(h.l1), "val_epochs": list(h.val_epochs),
                "val_loss": list(h.val_loss), "best_epoch": h.best_epoch, "stopped": h.stopped, "wall_s": h.wall_s},
        }
        return atomic_write(path, lambda fh: torch.save(payload, fh))

    @classmethod
    def load(cls, path: str | os.PathLike) -> "DeepKoopman":
        """Read a model written by :meth:`save` (``weights_only=True``).

        Raises
        ------
        ModelFileError
            If the file is missing, corrupted, of another format, or inconsistent.
        """
        path = Path(path)
        if not path.is_file():
            raise ModelFileError(f"{path}: no such model file")
        try:
            with warnings.catch_warnings():  # torch warns about foreign pickle protocols on stderr
                warnings.filterwarnings("ignore", message="Detected pickle protocol")
                payload = torch.load(path, map_location="cpu", weights_only=True)
        except pickle.UnpicklingError as exc:  # weights_only refused an object: never retry unsafely
            found = re.search(r"GLOBAL ([\w.]+)", str(exc))
            what = f" ({found.group(1)})" if found else ""
            raise ModelFileError(f"{path}: refused: the file holds Python objects{what} other than tensors and plain"
                                 " data; loading it could run code") from None
        except Exception as exc:  # RuntimeError, EOFError, zipfile errors
            raise ModelFileError(f"{path}: not a readable DKR model file ({_one_line(exc)})") from None
        if not isinstance(payload, dict) or payload.get("format") != _FORMAT:
            fmt = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
            raise ModelFileError(f"{path}: not a DKR model (format {fmt!r}, expected {_FORMAT!r})")
        for key, value in _tensors(payload):
            if value.is_complex() or not (value.is_floating_point() or value.dtype == torch.int64):
                raise ModelFileError(f"{path}: {key} must hold real numbers, got {value.dtype}")
            if value.numel() and not bool(torch.isfinite(value).all()):
                raise ModelFileError(f"{path}: {key} holds non-finite values")
            if value.numel() and float(value.abs().max()) > _MAX_ENTRY:
                raise ModelFileError(f"{path}: {key} holds values beyond {_MAX_ENTRY:g} in size "
                                     f"(largest {float(value.abs().max()):g}): not a trained model")
        scale = (payload.get("state_dict") or {}).get("scale") if isinstance(payload.get("state_dict"), dict) else None
        if isinstance(scale, torch.Tensor) and scale.numel() and not bool((scale > 0).all()):
            raise ModelFileError(f"{path}: state_dict.scale must be > 0 (the velocities are divided by it), "
                                 f"got {scale.tolist()}")
        for key in ("meta", "history"):
            if payload.get(key) is not None and not isinstance(payload[key], dict):
                raise ModelFileError(f"{path}: {key} must be a table, got {type(payload[key]).__name__}")
        try:
            raw_params = dict(payload["params"])
            raw_params.setdefault("input_map", "linear")  # files written before the input map existed
            params = DKRParams.from_dict(raw_params)
            model = cls(params)
            net = _Lifting(params).double()
            net.load_state_dict(payload["state_dict"])
            imap = net.input_map.to_numpy() if net.input_map is not None else None
            a_m, b_m, c_m, d_m = (payload[k].numpy().astype(np.float64) for k in ("A", "B", "C", "d"))
        except (KeyError, TypeError, RuntimeError, ValueError, AttributeError) as exc:
            raise ModelFileError(f"{path}: incomplete or inconsistent DKR model ({_one_line(exc)})") from None
        r = params.r
        if a_m.shape != (r, r) or b_m.shape != (r, 2) or c_m.shape != (3, r) or d_m.shape != (r,):
            raise ModelFileError(f"{path}: matrix shapes A {a_m.shape}, B {b_m.shape}, C {c_m.shape}, d {d_m.shape}"
                                 f" do not match r = {r}")
        if not all(np.isfinite(m).all() for m in (a_m, b_m, c_m, d_m)):
            raise ModelFileError(f"{path}: A, B or C holds non-finite values")
        model._net, model._A, model._B, model._C, model._d = net, a_m, b_m, c_m, d_m
        model._imap = imap
        model.meta = dict(payload.get("meta") or {})
        hist = payload.get("history")
        if isinstance(hist, dict):
            try:
                model.history = TrainingHistory(
                    train_loss=tuple(hist["train_loss"]), l1=tuple(hist["l1"]), val_epochs=tuple(hist["val_epochs"]),
                    val_loss=tuple(hist["val_loss"]), best_epoch=int(hist["best_epoch"]),
                    stopped=str(hist["stopped"]), wall_s=float(hist["wall_s"]))
            except (KeyError, TypeError, ValueError) as exc:
                raise ModelFileError(f"{path}: incomplete training history ({_one_line(exc)})") from None
        return model

    def __repr__(self) -> str:
        state = "fitted" if self._A is not None else "not fitted"
        return f"DeepKoopman({self.params!r}, {state})"
