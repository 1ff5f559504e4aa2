"""Transition data sets ``(nu_k, a_k, nu_k+1)`` for Koopman learning (paper eq. (10)).

File formats (both hold the same five columns groups, one row per transition):

``.npz`` (NumPy archive, loaded with ``allow_pickle=False``)
    arrays ``t`` (N,) s, ``nu`` (N, 3), ``a`` (N, 2), ``nu_next`` (N, 3), ``episode`` (N,) int64,
    and ``format`` = ``"c3d-transitions-1"``.
``.csv`` (text, comma separated, one header line)
    ``t,u,v,r,a_port,a_stbd,u_next,v_next,r_next,episode``; ``t`` is the time of ``nu_k`` in s,
    ``u, v`` in m/s, ``r`` in rad/s (body frame: x forward, y to port, r counter-clockwise),
    ``a_*`` the commands applied during ``[t, t + dt)`` in [-1, 1], ``*_next`` the measured
    velocity one control period later, ``episode`` an integer that labels one continuous run.

Rows of one episode are in time order; consecutive rows with a time step equal to the
episode's control period (within half a period) form a *segment*, along which multi-step
predictions are evaluated.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from c3d_asv.errors import C3DInputError, CommandError, DataError
from c3d_asv.io import atomic_write

__all__ = ["TransitionSet", "collect", "Plant", "CSV_HEADER", "NPZ_FORMAT"]

#: Largest |u|, |v| (m/s) and |r| (rad/s) a transition may hold.
_NU_MAX = 100.0
#: Control periods a data file may have, s: outside them its times are in other units (ms) or
#: the file's ``t`` column is not time.
DT_RANGE_S = (1e-3, 10.0)
#: Largest episode label: a float carries integers exactly up to 2^53 (1e30 cast to garbage).
_EPISODE_MAX = 2**53

CSV_HEADER: tuple[str, ...] = (
    "t", "u", "v", "r", "a_port", "a_stbd", "u_next", "v_next", "r_next", "episode",
)
NPZ_FORMAT = "c3d-transitions-1"


class Plant(Protocol):
    """What :func:`collect` needs from a vessel (the simulator, a ROS bridge, a toy)."""

    control_dt: float

    def reset(self, *, seed: int, initial_pose: tuple[float, float, float]) -> Any: ...

    def step(self, command: np.ndarray) -> Any: ...


@dataclass(frozen=True)
class TransitionSet:
    """Measured transitions ``(nu_k, a_k) -> nu_{k+1}``.

    Parameters
    ----------
    t : numpy.ndarray
        (N,) time of ``nu_k``, s.
    nu : numpy.ndarray
        (N, 3) measured body velocity ``(u, v, r)`` at ``t``: m/s, m/s, rad/s.
    a : numpy.ndarray
        (N, 2) command ``(a_port, a_starboard)`` in [-1, 1] held during the period.
    nu_next : numpy.ndarray
        (N, 3) measured velocity one control period later.
    episode : numpy.ndarray
        (N,) integer label of the continuous run each row belongs to.

    Raises
    ------
    DataError
        On wrong shapes, non-finite values or commands outside [-1, 1].

    Examples
    --------
    >>> import numpy as np
    >>> nu = np.zeros((5, 3)); a = np.zeros((4, 2))
    >>> ts = TransitionSet.from_trajectory(t=np.arange(5) * 0.1, nu=nu, a=a)
    >>> len(ts), ts.dt
    (4, 0.1)
    """

    t: np.ndarray
    nu: np.ndarray
    a: np.ndarray
    nu_next: np.ndarray
    episode: np.ndarray

    def __post_init__(self) -> None:
        self._validate(source="TransitionSet")

    def _validate(self, *, source: str) -> None:
        for name in ("t", "nu", "a", "nu_next", "episode"):
            kind = np.asarray(getattr(self, name)).dtype.kind
            if kind not in "iuf":  # complex lost its imaginary part, text and booleans were cast
                raise DataError(f"{source}: {name} must hold real numbers, got dtype "
                                f"{np.asarray(getattr(self, name)).dtype}")
        try:
            t = np.asarray(self.t, dtype=float).reshape(-1)
            nu = np.asarray(self.nu, dtype=float)
            a = np.asarray(self.a, dtype=float)
            nu_next = np.asarray(self.nu_next, dtype=float)
            ep_raw = np.asarray(self.episode)
        except (TypeError, ValueError) as exc:
            raise DataError(f"{source}: columns are not numeric ({exc})") from None
        n = t.shape[0]
        for name, arr, cols in (("nu", nu, 3), ("a", a, 2), ("nu_next", nu_next, 3)):
            if arr.ndim != 2 or arr.shape != (n, cols):
                raise DataError(f"{source}: {name} must have shape ({n}, {cols}), got {arr.shape}")
        if ep_raw.shape != (n,):
            raise DataError(f"{source}: episode must have shape ({n},), got {ep_raw.shape}")
        if ep_raw.size and not np.all(np.isfinite(ep_raw.astype(float))):
            raise DataError(f"{source}: episode labels must be finite integers")
        if ep_raw.size and np.any(ep_raw.astype(float) != np.round(ep_raw.astype(float))):
            raise DataError(f"{source}: episode labels must be integers")
        if ep_raw.size and np.abs(ep_raw.astype(float)).max() > _EPISODE_MAX:
            raise DataError(f"{source}: episode labels must be integers in [-2^53, 2^53], got "
                            f"{float(np.abs(ep_raw.astype(float)).max()):g}")
        episode = ep_raw.astype(np.int64)
        for name, arr in (("t", t), ("nu", nu), ("a", a), ("nu_next", nu_next)):
            bad = ~np.isfinite(arr)
            if bad.any():
                row = int(np.nonzero(bad.reshape(n, -1).any(axis=1) if arr.ndim > 1 else bad)[0][0])
                raise DataError(f"{source}: non-finite value in {name} at row {row}")
        for name, arr in (("nu", nu), ("nu_next", nu_next)):
            if arr.size and np.abs(arr).max() > _NU_MAX:   # no vessel: a unit or scaling mistake
                row = int(np.nonzero(np.abs(arr).max(axis=1) > _NU_MAX)[0][0])
                raise DataError(f"{source}: {name} at row {row} is {arr[row].tolist()}: velocities must lie in "
                                f"[-{_NU_MAX:g}, {_NU_MAX:g}] (m/s, rad/s)")
        if a.size and np.abs(a).max() > 1.0 + 1e-9:
            row = int(np.nonzero(np.abs(a).max(axis=1) > 1.0 + 1e-9)[0][0])
            raise DataError(f"{source}: command outside [-1, 1] at row {row}: {a[row].tolist()}")
        for ep in np.unique(episode):
            te = t[episode == ep]
            if te.size > 1 and np.any(np.diff(te) <= 0):
                raise DataError(f"{source}: times of episode {int(ep)} are not strictly increasing")
        for name, arr in (("t", t), ("nu", nu), ("a", a), ("nu_next", nu_next), ("episode", episode)):
            arr = np.array(arr, copy=True)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_trajectory(cls, *, t: np.ndarray, nu: np.ndarray, a: np.ndarray,
                        episode: int = 0) -> "TransitionSet":
        """Transitions from one trajectory: ``nu`` (K+1, 3) at times ``t`` (K+1,), ``a`` (K, 2).

        Transitions whose ``nu_k`` or ``nu_{k+1}`` is not finite (a sensor fault) are dropped.
        """
        t = np.asarray(t, dtype=float).reshape(-1)
        nu = np.asarray(nu, dtype=float)
        a = np.asarray(a, dtype=float)
        if nu.ndim != 2 or nu.shape[1] != 3 or a.ndim != 2 or a.shape[1] != 2:
            raise DataError(f"from_trajectory: nu must be (K+1, 3) and a (K, 2), got {nu.shape} and {a.shape}")
        if nu.shape[0] != a.shape[0] + 1 or t.shape[0] != nu.shape[0]:
            raise DataError(
                f"from_trajectory: need K+1 velocities and times for K commands, got {nu.shape[0]} velocities,"
                f" {t.shape[0]} times, {a.shape[0]} commands"
            )
        ok = np.isfinite(nu[:-1]).all(axis=1) & np.isfinite(nu[1:]).all(axis=1) & np.isfinite(a).all(axis=1)
        return cls(t=t[:-1][ok], nu=nu[:-1][ok], a=a[ok], nu_next=nu[1:][ok],
                   episode=np.full(int(ok.sum()), int(episode), dtype=np.int64))

    @classmethod
    def empty(cls) -> "TransitionSet":
        """A set with no transitions."""
        return cls(t=np.zeros(0), nu=np.zeros((0, 3)), a=np.zeros((0, 2)), nu_next=np.zeros((0, 3)),
                   episode=np.zeros(0, dtype=np.int64))

    @staticmethod
    def concat(sets: Iterable["TransitionSet"]) -> "TransitionSet":
        """Concatenate sets; episodes are renumbered so that runs of different sets stay apart.

        Episode labels of the k-th set are offset past every label used by the sets before it
        (labels within one set keep their order).
        """
        parts: list[TransitionSet] = list(sets)
        if not parts:
            return TransitionSet.empty()
        for p in parts:
            if not isinstance(p, TransitionSet):
                raise C3DInputError(f"concat takes TransitionSet objects, got {type(p).__name__}")
        offset = 0
        eps = []
        for p in parts:
            if len(p) == 0:
                eps.append(p.episode)
                continue
            uniq, inv = np.unique(p.episode, return_inverse=True)
            eps.append(inv.astype(np.int64) + offset)
            offset += uniq.size
        return TransitionSet(
            t=np.concatenate([p.t for p in parts]),
            nu=np.concatenate([p.nu for p in parts]),
            a=np.concatenate([p.a for p in parts]),
            nu_next=np.concatenate([p.nu_next for p in parts]),
            episode=np.concatenate(eps),
        )

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return int(self.t.shape[0])

    def subset(self, index: np.ndarray) -> "TransitionSet":
        """Rows selected by a boolean mask or an integer index array (order kept)."""
        idx = np.asarray(index)
        return TransitionSet(t=self.t[idx], nu=self.nu[idx], a=self.a[idx], nu_next=self.nu_next[idx],
                             episode=self.episode[idx])

    @property
    def dt(self) -> float:
        """Control period, s (median time step inside episodes; NaN with fewer than 2 rows)."""
        steps = [np.diff(self.t[self.episode == ep]) for ep in np.unique(self.episode)]
        steps = np.concatenate(steps) if steps else np.zeros(0)
        if not steps.size:
            return math.nan
        step = float(np.median(steps))
        return float(np.round(step, 12)) if abs(step) < 1e6 else step  # rounding 1e299 overflowed

    def segments(self) -> list[tuple[int, int]]:
        """Half-open row ranges ``[i, j)`` of consecutive transitions.

        Rows ``k`` and ``k + 1`` are consecutive when they belong to the same episode, their
        time step is within half a period of :attr:`dt`, and ``nu_next[k]`` equals ``nu[k + 1]``
        (to 1e-9), i.e. no sample was dropped between them.
        """
        n = len(self)
        if n == 0:
            return []
        dt = self.dt
        if n == 1 or not math.isfinite(dt):
            return [(0, n)]
        same = self.episode[1:] == self.episode[:-1]
        step = np.abs(np.diff(self.t) - dt) <= 0.5 * dt
        chained = np.all(np.abs(self.nu_next[:-1] - self.nu[1:]) <= 1e-9 * (1.0 + np.abs(self.nu[1:])), axis=1)
        link = same & step & chained
        breaks = np.nonzero(~link)[0] + 1
        starts = np.concatenate([[0], breaks])
        ends = np.concatenate([breaks, [n]])
        return [(int(s), int(e)) for s, e in zip(starts, ends)]

    def split(self, *, fraction: float = 0.8) -> tuple["TransitionSet", "TransitionSet"]:
        """Split each segment in time: its first ``fraction`` to the first set, the rest to the second.

        Splitting by time (not at random) keeps the second set a genuinely held-out stretch
        of each run, so multi-step predictions on it are not contaminated by training samples.

        Parameters
        ----------
        fraction : float
            Share of each segment (by rows) in the first set, in (0, 1).
        """
        if not (isinstance(fraction, (int, float)) and 0.0 < fraction < 1.0):
            raise C3DInputError(f"split fraction must be in (0, 1), got {fraction!r}")
        first = np.zeros(len(self), dtype=bool)
        for s, e in self.segments():
            cut = s + int(round(fraction * (e - s)))
            first[s:cut] = True
        return self.subset(first), self.subset(~first)

    # ------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> Path:
        """Write the set atomically; the format follows the suffix (``.npz`` or ``.csv``)."""
        path = Path(path)
        suffix = path.suffix.lower()
        if suffix == ".npz":
            def write(fh):
                np.savez(fh, t=self.t, nu=self.nu, a=self.a, nu_next=self.nu_next, episode=self.episode,
                         format=np.array(NPZ_FORMAT))
        elif suffix == ".csv":
            def write(fh):
                lines = [",".join(CSV_HEADER)]
                for k in range(len(self)):
                    vals = [self.t[k], *self.nu[k], *self.a[k], *self.nu_next[k]]
                    lines.append(",".join(repr(float(v)) for v in vals) + f",{int(self.episode[k])}")
                fh.write(("\n".join(lines) + "\n").encode())
        else:
            raise DataError(f"{path}: unknown data file suffix {path.suffix!r} (use .npz or .csv)")
        atomic_write(path, write)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "TransitionSet":
        """Read a set written by :meth:`save` (or a CSV log with the documented header).

        Raises
        ------
        DataError
            If the file is missing, truncated, has the wrong columns or bad values; the
            message names the file and the problem.
        """
        path = Path(path)
        if not path.is_file():
            raise DataError(f"{path}: no such data file")
        suffix = path.suffix.lower()
        if suffix == ".npz":
            return cls._load_npz(path)
        if suffix == ".csv":
            return cls._load_csv(path)
        raise DataError(f"{path}: unknown data file suffix {path.suffix!r} (use .npz or .csv)")

    @classmethod
    def _load_npz(cls, path: Path) -> "TransitionSet":
        try:
            with np.load(path, allow_pickle=False) as z:
                keys = set(z.files)
                missing = {"t", "nu", "a", "nu_next", "episode"} - keys
                if missing:
                    raise DataError(f"{path}: missing arrays {sorted(missing)}")
                if "format" in keys and str(z["format"]) != NPZ_FORMAT:
                    raise DataError(f"{path}: format {str(z['format'])!r} is not {NPZ_FORMAT!r}")
                arrays = {k: z[k] for k in ("t", "nu", "a", "nu_next", "episode")}
        except DataError:
            raise
        except Exception as exc:  # zipfile.BadZipFile, OSError, ValueError (pickled object arrays)
            raise DataError(f"{path}: not a readable .npz transition file ({type(exc).__name__}: {exc})") from None
        try:
            return cls(**arrays)._checked_period()
        except DataError as exc:
            raise DataError(f"{path}: {str(exc).removeprefix('TransitionSet: ')}") from None

    def _checked_period(self) -> "TransitionSet":
        """``self`` if its control period (:attr:`dt`) lies in :data:`DT_RANGE_S` (a file's check).

        Raises
        ------
        DataError
            Naming the period (times in milliseconds give 100 s).
        """
        dt, (low, high) = self.dt, DT_RANGE_S
        if math.isfinite(dt) and not low <= dt <= high:
            raise DataError(f"TransitionSet: the control period (median time step) is {dt:g} s; it must lie in "
                            f"[{low:g}, {high:g}] s (are the times in seconds?)")
        return self

    @classmethod
    def _load_csv(cls, path: Path) -> "TransitionSet":
        try:
            with open(path, newline="") as fh:
                reader = csv.reader(fh)
                try:
                    header = [h.strip() for h in next(reader)]
                except StopIteration:
                    raise DataError(f"{path}: empty file (expected header {','.join(CSV_HEADER)})") from None
                if tuple(header) != CSV_HEADER:
                    raise DataError(f"{path}: header is {','.join(header)!r}, expected {','.join(CSV_HEADER)!r}")
                rows = []
                for line_no, row in enumerate(reader, start=2):
                    if not row or all(not c.strip() for c in row):
                        continue
                    if len(row) != len(CSV_HEADER):
                        raise DataError(f"{path}: line {line_no} has {len(row)} fields, expected {len(CSV_HEADER)}")
                    try:
                        rows.append([float(c) for c in row])
                    except ValueError:
                        raise DataError(f"{path}: line {line_no} has a non-numeric field: {row}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise DataError(f"{path}: cannot read ({exc})") from None
        data = np.asarray(rows, dtype=float).reshape(-1, len(CSV_HEADER))
        try:
            return cls(t=data[:, 0], nu=data[:, 1:4], a=data[:, 4:6], nu_next=data[:, 6:9],
                       episode=data[:, 9])._checked_period()
        except DataError as exc:
            raise DataError(f"{path}: {str(exc).removeprefix('TransitionSet: ')}") from None


def collect(plant: Plant, commands: np.ndarray, *, seed: int,
            initial_pose: Sequence[float] = (0.0, 0.0, 0.0), episode: int = 0) -> TransitionSet:
    """Drive a plant with a command sequence and record the measured transitions.

    The plant is reset with ``seed`` and ``initial_pose``; then each command is applied for
    one control period. Only measurements (``Observation.nu``, ``Observation.t``) are
    recorded, as the controller would see them; transitions touching a non-finite
    measurement are dropped (this breaks the segment there).

    Parameters
    ----------
    plant : Plant
        Anything with ``reset(*, seed, initial_pose) -> Observation`` and
        ``step(command) -> Observation``.
    commands : numpy.ndarray
        (K, 2) commands ``(a_port, a_starboard)`` in [-1, 1].
    seed : int
        Seed for the plant's randomness (noise, gusts).
    initial_pose : sequence of float
        ``(x, y, psi)`` at reset: m, m, rad.
    episode : int
        Episode label of the recorded rows.

    Returns
    -------
    TransitionSet
        Up to K transitions.
    """
    cmds = np.asarray(commands, dtype=float)
    if cmds.ndim != 2 or cmds.shape[1] != 2:
        raise CommandError(f"commands must have shape (K, 2), got {cmds.shape}")
    if not np.isfinite(cmds).all() or (cmds.size and np.abs(cmds).max() > 1.0):
        raise CommandError("commands must be finite and within [-1, 1]")
    obs = plant.reset(seed=seed, initial_pose=tuple(float(v) for v in initial_pose))
    times = [float(obs.t)]
    nus = [np.asarray(obs.nu, dtype=float).copy()]
    for a in cmds:
        obs = plant.step(a)
        times.append(float(obs.t))
        nus.append(np.asarray(obs.nu, dtype=float).copy())
    return TransitionSet.from_trajectory(t=np.asarray(times), nu=np.asarray(nus), a=cmds, episode=episode)
