"""Figures of the excitation design (matplotlib, Agg backend, files written atomically).

- :func:`plot_excitation`: the random-walk signal and its Fourier transform (the paper's
  excitation figure), with the design spectrum and optionally the vessel's poles.
- :func:`plot_step_response`: the step input and response with the fitted model, and the
  fitted model's Bode plot with its poles marked (the paper's step-response figure).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from c3d_asv.errors import C3DInputError
from c3d_asv.io import atomic_savefig

__all__ = ["plot_excitation", "plot_step_response", "save_figure"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | os.PathLike) -> Path:
    """Save a matplotlib figure atomically (temporary file in the same folder, then rename)."""
    try:
        return atomic_savefig(fig, path, dpi=120, bbox_inches="tight")
    finally:
        import matplotlib.pyplot as plt

        plt.close(fig)
    return path


def plot_excitation(commands: np.ndarray, *, control_dt: float, path: str | os.PathLike, params=None,
                    poles_hz: tuple[float, ...] = ()) -> Path:
    """Random-walk commands over time (top) and the magnitude of their Fourier transform (bottom).

    Parameters
    ----------
    commands : numpy.ndarray
        (K, 2) commands ``(a_port, a_starboard)``.
    control_dt : float
        Control period, s.
    path : path-like
        Output image (``.png``, ``.pdf``, ``.svg``).
    params : RandomWalkParams, optional
        If given, the design spectrum (:meth:`RandomWalkParams.spectrum`) is overlaid.
    poles_hz : tuple of float
        Frequencies to mark with vertical lines (e.g. the fitted step-response poles), Hz.
    """
    a = np.asarray(commands, dtype=float)
    if a.ndim != 2 or a.shape[1] != 2 or len(a) < 4:
        raise C3DInputError(f"commands must have shape (K >= 4, 2), got {a.shape}")
    plt = _pyplot()
    t = np.arange(len(a)) * control_dt
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7.5, 6.0))
    ax1.step(t, a[:, 0], where="post", lw=1.0, label="port")
    ax1.step(t, a[:, 1], where="post", lw=1.0, label="starboard", alpha=0.8)
    ax1.set_xlabel("time (s)")
    ax1.set_ylabel("command")
    ax1.set_ylim(-1.05, 1.05)
    ax1.legend(loc="upper right", fontsize=8)
    ax1.set_title("Random-walk excitation")
    freqs = np.fft.rfftfreq(len(a), d=control_dt)
    tops = [1e-12]
    for j, name in enumerate(("port", "starboard")):
        x = a[:, j] - a[:, j].mean()
        psd = (np.abs(np.fft.rfft(x)) ** 2) * control_dt / len(a)  # one-sided periodogram / 2, 1/Hz
        ax2.loglog(freqs[1:], psd[1:], lw=0.7, alpha=0.7, label=f"{name} (periodogram)")
        tops.append(float(psd[1:].max()))
    if params is not None:
        f = freqs[1:]
        ax2.loglog(f, params.spectrum(f), "k", lw=1.5, label="design spectrum")
        ax2.axvline(params.corner_hz, color="k", ls=":", lw=1.0)
    for i, p in enumerate(poles_hz):
        ax2.axvline(p, color="C3", ls="--", lw=1.0, label="identified poles" if i == 0 else None)
    top = max(tops)
    ax2.set_ylim(top * 1e-6, top * 3.0)  # hide the hold's sinc zeros
    ax2.set_xlabel("frequency (Hz)")
    ax2.set_ylabel("power spectral density (1/Hz)")
    ax2.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_step_response(test, fit, *, path: str | os.PathLike, output_label: str = "surge speed u (m/s)") -> Path:
    """Step input and response with the fitted model (left), Bode plot with poles marked (right).

    Parameters
    ----------
    test : StepTest
        The recorded step test.
    fit : StepResponseFit
        The fitted two-pole plus delay model.
    path : path-like
        Output image.
    output_label : str
        Label of the response axis.
    """
    plt = _pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(11.0, 6.0), gridspec_kw={"width_ratios": [1.2, 1.0]})
    ax_in, ax_mag = axes[0]
    ax_out, ax_ph = axes[1]
    ax_in.step(test.t, test.command, where="post", color="C0")
    ax_in.set_ylabel("command")
    ax_in.set_title("Step input and response")
    ax_out.plot(test.t, test.response, ".", ms=2.5, color="C7", label="measured")
    ax_out.plot(test.t, fit.response(test.t, step_time_s=test.step_time_s, amplitude=test.amplitude), "C3",
                lw=1.5, label=f"fit: K={fit.gain:.3g}, tau=({fit.tau_slow_s:.2f}, {fit.tau_fast_s:.2f}) s,"
                              f" L={fit.delay_s:.2f} s")
    ax_out.axvline(test.step_time_s, color="k", ls=":", lw=0.8)
    ax_out.set_xlabel("time (s)")
    ax_out.set_ylabel(output_label)
    ax_out.legend(fontsize=8, loc="lower right")
    slow, fast = fit.poles_hz
    f = np.logspace(math.log10(slow) - 2, math.log10(fast) + 1.5, 500)
    h = fit.frequency_response(f)
    ax_mag.semilogx(f, 20 * np.log10(np.abs(h)), "C0")
    ax_mag.set_ylabel("magnitude (dB)")
    ax_mag.set_title("Bode plot of the fitted model")
    ax_ph.semilogx(f, np.degrees(np.unwrap(np.angle(h))), "C0")
    ax_ph.set_ylabel("phase (deg)")
    ax_ph.set_xlabel("frequency (Hz)")
    for ax in (ax_mag, ax_ph):
        ax.axvline(slow, color="C3", ls="--", lw=1.0, label=f"vessel pole {slow:.3g} Hz")
        ax.axvline(fast, color="C2", ls="--", lw=1.0, label=f"thruster pole {fast:.3g} Hz")
        ax.grid(True, which="both", alpha=0.3)
    ax_mag.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    return save_figure(fig, path)
