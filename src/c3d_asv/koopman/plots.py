"""Figures of learned models: predicted against measured velocities."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from c3d_asv.errors import C3DInputError, DataError
from c3d_asv.excitation.plots import _pyplot, save_figure
from c3d_asv.koopman.data import TransitionSet

__all__ = ["plot_predictions", "plot_training"]

_LABELS = ("u (m/s)", "v (m/s)", "r (rad/s)")


def plot_predictions(models, data: TransitionSet, *, path: str | os.PathLike, horizon: int = 100,
                     duration_s: float = 60.0) -> Path:
    """Measured velocities and open-loop predictions restarted every ``horizon`` steps.

    From the start of the longest segment of ``data``, each model predicts ``horizon``
    steps from the measured velocity with the recorded commands, then restarts from the
    measurement (dots mark the restarts), for ``duration_s`` seconds.

    Parameters
    ----------
    models : model or mapping of name to model
        Objects with ``predict(nu0, actions)`` (DKR, FastKoopman, DMDc, EDMDc).
    data : TransitionSet
        Held-out data.
    path : path-like
        Output image.
    horizon : int
        Open-loop prediction length, steps.
    duration_s : float
        Length of the plotted stretch, s.
    """
    if not isinstance(models, Mapping):
        models = {getattr(models, "name", type(models).__name__): models}
    if not models:
        raise C3DInputError("plot_predictions needs at least one model")
    segs = data.segments()
    if not segs:
        raise DataError("plot_predictions: the data set is empty")
    s, e = max(segs, key=lambda se: se[1] - se[0])
    dt = data.dt if np.isfinite(data.dt) else 0.1
    n = min(e - s, max(1, int(round(duration_s / dt))))
    t = data.t[s:s + n] + dt
    true = data.nu_next[s:s + n]
    plt = _pyplot()
    fig, axes = plt.subplots(3, 1, figsize=(9.0, 7.0), sharex=True)
    for j, ax in enumerate(axes):
        ax.plot(t, true[:, j], color="k", lw=1.2, label="measured")
        ax.set_ylabel(_LABELS[j])
        ax.grid(True, alpha=0.3)
    for c, (name, model) in enumerate(models.items()):
        pred = np.empty((n, 3))
        for k0 in range(0, n, horizon):
            k1 = min(n, k0 + horizon)
            delay = int(getattr(model, "input_delay_steps", 0) or 0)
            if delay:  # the commands before the restart (0 before the segment, which starts at rest)
                past = np.zeros((delay, 2))
                first = max(s, s + k0 - delay)
                past[delay - (s + k0 - first):] = data.a[first:s + k0]
                pred[k0:k1] = model.predict(data.nu[s + k0], data.a[s + k0:s + k1], past_actions=past)
            else:
                pred[k0:k1] = model.predict(data.nu[s + k0], data.a[s + k0:s + k1])
        for j, ax in enumerate(axes):
            ax.plot(t, pred[:, j], color=f"C{c}", lw=1.0, label=name)
            ax.plot(t[::horizon] - dt, data.nu[s:s + n:horizon, j], "o", color=f"C{c}", ms=3)
    axes[0].legend(fontsize=8, loc="upper right", ncol=len(models) + 1)
    axes[0].set_title(f"Open-loop predictions, restarted every {horizon * dt:g} s")
    axes[-1].set_xlabel("time (s)")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_training(history, *, path: str | os.PathLike) -> Path:
    """Training loss and validation rollout error against epochs (:class:`TrainingHistory`)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    ax.semilogy(np.arange(1, len(history.train_loss) + 1), history.train_loss, label="training loss")
    if history.val_epochs:
        ax.semilogy(history.val_epochs, history.val_loss, "o-", ms=3, label="validation rollout error")
    ax.axvline(history.best_epoch, color="k", ls=":", lw=1.0, label=f"kept (epoch {history.best_epoch})")
    ax.set_xlabel("epoch")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)
