"""Open-loop multi-step prediction errors of lifted linear models."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from c3d_asv.errors import C3DInputError, DataError
from c3d_asv.koopman.base import STATE_NAMES
from c3d_asv.koopman.data import TransitionSet

__all__ = ["prediction_rmse", "prediction_report", "multistep_predictions", "linear_input_floor"]


def _check_horizons(horizons: Sequence[int]) -> tuple[int, ...]:
    hs = tuple(int(h) for h in horizons)
    if not hs or any(h < 1 for h in hs):
        raise C3DInputError(f"horizons must be positive step counts, got {horizons!r}")
    return hs


def multistep_predictions(model, data: TransitionSet, *, horizon: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Roll the model out from every row of ``data`` along its segment.

    Returns
    -------
    pred : numpy.ndarray
        (N, horizon, 3) predictions ``nu_hat_{k+1} .. nu_hat_{k+horizon}`` started at row ``k``
        from the measured ``nu_k`` with the recorded commands.
    true : numpy.ndarray
        (N, horizon, 3) measured velocities at the same times (NaN where the segment ends).
    valid : numpy.ndarray
        (N, horizon) bool, True where the segment is long enough.

    Notes
    -----
    A model whose lifted state carries the last ``k`` commands (``input_delay_steps``) gets
    them from the data; before the start of a segment they are taken as 0 (a run that starts
    at rest with the motors off, as :func:`~c3d_asv.koopman.data.collect` records).
    """
    n = len(data)
    seg_end = np.empty(n, dtype=np.int64)
    for s, e in data.segments():
        seg_end[s:e] = e
    rows = np.arange(n)
    steps = np.arange(horizon)
    idx = rows[:, None] + steps[None, :]
    valid = idx < seg_end[:, None]
    idx_c = np.minimum(idx, n - 1)
    actions = data.a[idx_c]
    delay = int(getattr(model, "input_delay_steps", 0) or 0)
    if delay:
        seg_start = np.empty(n, dtype=np.int64)
        for s, e in data.segments():
            seg_start[s:e] = s
        back = rows[:, None] - np.arange(delay, 0, -1)[None, :]  # time order: a_{k-delay} .. a_{k-1}
        past = np.where((back >= seg_start[:, None])[..., None], data.a[np.maximum(back, 0)], 0.0)
        pred = model.rollout(data.nu, actions, past_actions=past)
    else:
        pred = model.rollout(data.nu, actions)
    true = np.where(valid[..., None], data.nu_next[idx_c], np.nan)
    return pred, true, valid


def prediction_report(model, data: TransitionSet, *, horizons: Sequence[int] = (1, 10, 50, 100),
                      scale: np.ndarray | None = None) -> dict:
    """Per-state and mean normalised RMSE at each horizon.

    The error at horizon ``h`` is ``nu_hat_{k+h} - nu_{k+h}`` for every start ``k`` whose
    segment extends ``h`` steps (prediction open loop from the measured ``nu_k`` with the
    recorded commands); each state's RMSE is divided by that state's standard deviation over
    ``data`` (or by ``scale``), and the mean is over ``u, v, r``.

    Returns
    -------
    dict
        ``{"dt": s, "scale": [..], "horizons": {h: {"rmse": mean, "u": .., "v": .., "r": ..,
        "n": starts, "seconds": h * dt}}}``.
    """
    hs = _check_horizons(horizons)
    if len(data) == 0:
        raise DataError("prediction_rmse: the data set is empty")
    std = np.std(data.nu, axis=0) if scale is None else np.asarray(scale, dtype=float)
    std = np.where(std > 1e-12, std, 1.0)
    pred, true, valid = multistep_predictions(model, data, horizon=max(hs))
    out: dict = {"dt": data.dt, "scale": std.tolist(), "horizons": {}}
    for h in hs:
        ok = valid[:, h - 1]
        if not ok.any():
            raise DataError(f"prediction_rmse: no segment of the data is {h} steps long")
        err = (pred[ok, h - 1, :] - true[ok, h - 1, :]) / std
        per = np.sqrt(np.mean(err**2, axis=0))
        entry = {name: float(v) for name, v in zip(STATE_NAMES, per)}
        entry["rmse"] = float(per.mean())
        entry["n"] = int(ok.sum())
        entry["seconds"] = float(h * data.dt)
        out["horizons"][h] = entry
    return out


def prediction_rmse(model, data: TransitionSet, *, horizons: Sequence[int] = (1, 10, 50, 100)) -> dict[int, float]:
    """Normalised multi-step open-loop RMSE, averaged over ``u, v, r``, per horizon (steps).

    See :func:`prediction_report` for the definition; this returns ``{h: rmse}``.

    Examples
    --------
    >>> import numpy as np
    >>> from c3d_asv.koopman import DMDc, collect
    >>> from c3d_asv.koopman.toys import LinearToy
    >>> data = collect(LinearToy(), np.random.default_rng(0).uniform(-1, 1, (400, 2)), seed=0)
    >>> err = prediction_rmse(DMDc().fit(data), data, horizons=(1, 10))
    >>> err[10] < 1e-8
    True
    """
    rep = prediction_report(model, data, horizons=horizons)
    return {h: v["rmse"] for h, v in rep["horizons"].items()}


def linear_input_floor(train: TransitionSet, test: TransitionSet, *, horizon: int = 100, degree: int = 3) -> dict:
    """Error floor at ``horizon`` of every model whose prediction is linear in the inputs.

    Any lifted linear model (eq. (3)) predicts
    ``nu_hat_{k+h} = C A^h g(nu_k) + sum_j C A^{h-1-j} B a_{k+j}``: some function of ``nu_k``
    plus a *linear* function of the ``h`` commands. This fits the most general such predictor
    we can afford directly, by least squares on ``train``: a polynomial of degree ``degree`` in
    ``nu_k`` (with a constant) plus a free linear map of all ``h`` commands (``2 h``
    coefficients per state, no Koopman structure imposed), and reports its normalised RMSE
    on ``test`` (same definition as :func:`prediction_report`). With ample training data it
    estimates how low the 10 s error of DMDc, EDMDc or the DKR can possibly go.

    Returns
    -------
    dict
        ``{"rmse": mean, "u": .., "v": .., "r": .., "n_train": .., "n_test": ..}``.
    """
    import itertools

    scale = np.std(train.nu, axis=0)
    scale = np.where(scale > 1e-12, scale, 1.0)
    exps = np.array([e for e in itertools.product(range(degree + 1), repeat=3) if sum(e) <= degree], dtype=float)

    def design(d: TransitionSet) -> tuple[np.ndarray, np.ndarray]:
        rows, targets = [], []
        for s, e in d.segments():
            if e - s < horizon:
                continue
            k = np.arange(s, e - horizon + 1)
            x = d.nu[k] / scale
            poly = np.prod(x[:, None, :] ** exps[None, :, :], axis=2)
            acts = d.a[k[:, None] + np.arange(horizon)[None, :]].reshape(len(k), -1)
            rows.append(np.hstack([poly, acts]))
            targets.append(d.nu_next[k + horizon - 1])
        if not rows:
            raise DataError(f"linear_input_floor: no segment is {horizon} steps long")
        return np.vstack(rows), np.vstack(targets)

    x_tr, y_tr = design(train)
    x_te, y_te = design(test)
    w = np.linalg.lstsq(x_tr, y_tr, rcond=None)[0]
    std = np.std(test.nu, axis=0)
    std = np.where(std > 1e-12, std, 1.0)
    per = np.sqrt(np.mean(((x_te @ w - y_te) / std) ** 2, axis=0))
    out = {name: float(v) for name, v in zip(STATE_NAMES, per)}
    out.update({"rmse": float(per.mean()), "n_train": int(len(x_tr)), "n_test": int(len(x_te))})
    return out
