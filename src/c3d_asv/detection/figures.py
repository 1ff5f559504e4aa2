"""The paper's detector figure: statistic against time, threshold line, change instant."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from c3d_asv.errors import C3DInputError
from c3d_asv.io import atomic_savefig

__all__ = ["plot_detector"]


def plot_detector(times: Sequence[float], ratio: Sequence[float], threshold: float,
                  change_time: float | None, detection_time: float | None, path: str | os.PathLike,
                  *, ylabel: str = "decision statistic", title: str | None = None):
    """Plot a detector statistic with its threshold and the change/detection instants.

    Parameters
    ----------
    times : sequence of float
        Times of the samples, s.
    ratio : sequence of float
        The statistic at each time (the paper plots :math:`p_k / \\bar p_k`; for the CUSUM
        rules it is the cumulative sum). NaN samples (detector not warm) are not drawn.
    threshold : float
        Alarm threshold (red horizontal line; the paper's :math:`c = 2`).
    change_time : float or None
        When the plant changed, s (dashed vertical line).
    detection_time : float or None
        When the detector raised its alarm, s (dotted vertical line, with the delay).
    path : str or path-like
        Output file (format from the suffix, e.g. ``.png``, ``.pdf``); written atomically.
    ylabel, title : str
        Axis label and optional title.

    Returns
    -------
    matplotlib.figure.Figure
        The figure (already saved; close it with ``matplotlib.pyplot.close``).
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    t = np.asarray(times, dtype=float)
    y = np.asarray(ratio, dtype=float)
    if t.ndim != 1 or y.shape != t.shape or t.size == 0:
        raise C3DInputError(f"plot_detector: times and ratio must be 1-D of equal length, got {t.shape}, {y.shape}")
    if not math.isfinite(threshold):
        raise C3DInputError(f"plot_detector: threshold must be finite, got {threshold!r}")
    out = Path(path)
    if not out.parent.exists():
        raise C3DInputError(f"plot_detector: folder {str(out.parent)!r} does not exist")
    fig, ax = plt.subplots(figsize=(7.0, 3.2))
    ax.plot(t, y, color="tab:blue", lw=1.2, label="statistic")
    ax.axhline(threshold, color="red", lw=1.2, label=f"threshold {threshold:.3g}")
    if change_time is not None and math.isfinite(change_time):
        ax.axvline(change_time, color="black", ls="--", lw=1.0, label=f"change at {change_time:.1f} s")
    if detection_time is not None and math.isfinite(detection_time):
        lab = f"alarm at {detection_time:.1f} s"
        if change_time is not None and math.isfinite(change_time):
            lab += f" (delay {detection_time - change_time:.1f} s)"
        ax.axvline(detection_time, color="tab:green", ls=":", lw=1.5, label=lab)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, out, dpi=120)
    return fig
