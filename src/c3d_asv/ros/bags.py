"""Recorded ROS 1 bags -> training sets, with the PyPI package ``rosbags`` (no ROS needed).

A run recorded with ``rosbag record`` (the state topic and the two thrust topics) becomes a
:class:`~c3d_asv.koopman.data.TransitionSet` of ``(nu_k, a_k, nu_{k+1})`` on the control grid
(paper eq. (10)):

- *Grid.* ``t_k = k dt`` from the first valid state (its header stamp is time 0), up to the
  last state.
- *Velocity.* ``nu_k`` is the body velocity of the state message stamped at ``t_k`` (within
  ``dt/1000``), else linearly interpolated between the two states around ``t_k`` when they
  are at most ``max_gap_s`` apart, else missing (the transition is dropped and the segment
  breaks there). Non-finite and out-of-order states are discarded first. The twist frame
  follows :mod:`c3d_asv.ros.convert` (VRX's p3d: world).
- *Command.* Float32 commands carry no stamp, so their bag (receive) time is used: ``a_k`` is,
  per thruster, the command in effect at ``t_k + command_phase * dt`` (zero-order hold; the
  default 0.5 takes the command held for most of the period, robust to the phase of a
  timer-driven controller), clipped to [-1, 1]; a command older than ``cmd_timeout_s`` is 0,
  as the thrusters apply it (VRX: 1 s). Before the first command of each side, ``a_k`` is
  missing.

Header stamps and bag times must come from the same clock (the recorder and the state
publisher on one computer or synchronised; under simulated time both follow ``/clock``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from c3d_asv.errors import C3DInputError, DataError
from c3d_asv.ros.config import Topics
from c3d_asv.ros.convert import check_twist_frame, state_from_odometry

__all__ = ["BagStates", "read_states", "read_commands", "transitions_from_bag", "bag_topics"]

_ODOM = "nav_msgs/msg/Odometry"
_FLOAT32 = "std_msgs/msg/Float32"


def _open(path: Path):
    try:
        from rosbags.rosbag1 import Reader, ReaderError
        from rosbags.typesys import Stores, get_typestore
    except ImportError:  # pragma: no cover - rosbags is a declared dependency of the 'bags' extra
        raise C3DInputError('reading bags needs the rosbags package: pip install "c3d-asv[bags]"') from None
    path = Path(path)
    if not path.is_file():
        hint = " (an unfinished recording: run 'rosbag reindex' on the .bag.active file)" \
            if Path(str(path) + ".active").is_file() else ""
        raise DataError(f"{path}: no such bag file{hint}")
    # a file that is no bag may fail to parse in other ways than ReaderError (a header that is no
    # text, a length past the end)
    errors = (ReaderError, UnicodeDecodeError, ValueError, KeyError, IndexError, EOFError)
    try:
        reader = Reader(path)
        reader.open()
    except errors as exc:
        raise DataError(f"{path}: not a readable ROS 1 bag ({type(exc).__name__}: {exc})") from None
    return reader, get_typestore(Stores.ROS1_NOETIC), errors


def bag_topics(path: str | Path) -> dict[str, str]:
    """Topic -> message type of a bag."""
    reader, _, _ = _open(Path(path))
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def _connections(reader, path: Path, topic: str, msgtype: str):
    conns = [c for c in reader.connections if c.topic == topic]
    if not conns:
        have = ", ".join(sorted({c.topic for c in reader.connections})) or "none"
        raise DataError(f"{path}: no topic {topic!r} in the bag (topics: {have})")
    bad = [c.msgtype for c in conns if c.msgtype != msgtype]
    if bad:
        raise DataError(f"{path}: topic {topic!r} has type {bad[0]}, expected {msgtype}")
    return conns


@dataclass(frozen=True)
class BagStates:
    """States read from a bag (valid ones only, in stamp order).

    Attributes
    ----------
    stamp_ns : numpy.ndarray
        (N,) int64 header stamps, ns.
    eta, nu : numpy.ndarray
        (N, 3) pose ``(x, y, psi)`` and body velocity ``(u, v, r)``.
    discarded : int
        Messages dropped as non-finite or out of order.
    """

    stamp_ns: np.ndarray
    eta: np.ndarray
    nu: np.ndarray
    discarded: int


def read_states(path: str | Path, *, odom_topic: str = Topics().odom, twist_frame: str = "world") -> BagStates:
    """Read the nav_msgs/Odometry states of a bag.

    Raises
    ------
    DataError
        Missing file, unreadable bag, missing topic or wrong type.
    """
    check_twist_frame(twist_frame)
    path = Path(path)
    reader, store, reader_error = _open(path)
    stamps, etas, nus = [], [], []
    try:
        conns = _connections(reader, path, odom_topic, _ODOM)
        for conn, _bag_ns, raw in reader.messages(connections=conns):
            msg = store.deserialize_ros1(raw, conn.msgtype)
            _, eta, nu = state_from_odometry(msg, twist_frame=twist_frame)
            st = msg.header.stamp
            stamps.append(int(st.sec) * 1_000_000_000 + int(st.nanosec))
            etas.append(eta)
            nus.append(nu)
    except reader_error as exc:
        raise DataError(f"{path}: truncated or corrupt bag ({exc})") from None
    finally:
        reader.close()
    stamp_ns = np.asarray(stamps, dtype=np.int64)
    eta = np.asarray(etas, dtype=float).reshape(-1, 3)
    nu = np.asarray(nus, dtype=float).reshape(-1, 3)
    keep = np.zeros(len(stamp_ns), dtype=bool)
    last = None
    for i in range(len(stamp_ns)):  # in arrival order, as the backseat's fail-safe sees them
        if np.all(np.isfinite(eta[i])) and np.all(np.isfinite(nu[i])) and (last is None or stamp_ns[i] > last):
            keep[i] = True
            last = stamp_ns[i]
    return BagStates(stamp_ns[keep], eta[keep], nu[keep], int((~keep).sum()))


def read_commands(path: str | Path, *, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """``(bag_time_ns, value)`` of a std_msgs/Float32 topic, in recording order."""
    path = Path(path)
    reader, store, reader_error = _open(path)
    times, values = [], []
    try:
        conns = _connections(reader, path, topic, _FLOAT32)
        for conn, bag_ns, raw in reader.messages(connections=conns):
            times.append(int(bag_ns))
            values.append(float(store.deserialize_ros1(raw, conn.msgtype).data))
    except reader_error as exc:
        raise DataError(f"{path}: truncated or corrupt bag ({exc})") from None
    finally:
        reader.close()
    times_ns = np.asarray(times, dtype=np.int64)
    order = np.argsort(times_ns, kind="stable")
    return times_ns[order], np.asarray(values, dtype=float)[order]


def _positive(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise C3DInputError(f"{name}: must be a number > 0, got {value!r}")
    return float(value)


def transitions_from_bag(
    path: str | Path,
    *,
    odom_topic: str = Topics().odom,
    cmd_topics: tuple[str, str] = (Topics().left_cmd, Topics().right_cmd),
    control_dt: float = 0.1,
    twist_frame: str = "world",
    command_phase: float = 0.5,
    max_gap_s: float | None = None,
    cmd_timeout_s: float | None = 1.0,
    episode: int = 0,
):
    """Turn a recorded bag into a :class:`~c3d_asv.koopman.data.TransitionSet` (see module docstring).

    Parameters
    ----------
    path : path
        The ``.bag`` file.
    odom_topic : str
        nav_msgs/Odometry state topic.
    cmd_topics : (str, str)
        std_msgs/Float32 topics of the port (left) and starboard (right) commands.
    control_dt : float
        Control period of the grid, s.
    twist_frame : {"world", "body"}
        Frame of the Odometry's linear twist.
    command_phase : float
        Where in each period the held command is read, fraction of ``dt`` in [0, 1).
    max_gap_s : float, optional
        Longest gap between states bridged by interpolation, s (default ``1.5 * control_dt``).
    cmd_timeout_s : float or None
        Commands older than this are 0, s (None: held for ever).
    episode : int
        Episode label of the rows.

    Returns
    -------
    TransitionSet
        Times relative to the first valid state, s.

    Raises
    ------
    DataError
        Unreadable bag, missing topics, or no state at all.
    """
    from c3d_asv.koopman.data import TransitionSet

    dt = _positive("control_dt", control_dt)
    if not (isinstance(command_phase, (int, float)) and 0.0 <= command_phase < 1.0):
        raise C3DInputError(f"command_phase: must be in [0, 1), got {command_phase!r}")
    gap = 1.5 * dt if max_gap_s is None else _positive("max_gap_s", max_gap_s)
    timeout = None if cmd_timeout_s is None else _positive("cmd_timeout_s", cmd_timeout_s)
    if len(cmd_topics) != 2:
        raise C3DInputError(f"cmd_topics: need (port, starboard) topics, got {cmd_topics!r}")
    states = read_states(path, odom_topic=odom_topic, twist_frame=twist_frame)
    if len(states.stamp_ns) == 0:
        raise DataError(f"{path}: no valid state on {odom_topic!r}")
    t0 = int(states.stamp_ns[0])
    ts = (states.stamp_ns - t0) * 1e-9
    n = int(math.floor(ts[-1] / dt + 1e-6)) + 1
    grid = np.arange(n) * dt
    nu = _resample(ts, states.nu, grid, tol=1e-3 * dt, gap=gap)
    a = np.full((n, 2), np.nan)
    for side, topic in enumerate(cmd_topics):
        tc_ns, val = read_commands(path, topic=topic)
        tc = (tc_ns - t0) * 1e-9
        at = grid + command_phase * dt
        idx = np.searchsorted(tc, at + 1e-9, side="right") - 1  # last command at or before
        ok = idx >= 0
        col = np.full(n, np.nan)
        col[ok] = np.clip(val[idx[ok]], -1.0, 1.0)
        col[ok & ~np.isfinite(col)] = 0.0
        if timeout is not None:
            stale = ok & (at - tc[np.maximum(idx, 0)] > timeout + 1e-9)
            col[stale] = 0.0
        a[:, side] = col
    return TransitionSet.from_trajectory(t=grid, nu=nu, a=a[:-1], episode=episode)


def _resample(ts: np.ndarray, values: np.ndarray, grid: np.ndarray, *, tol: float, gap: float) -> np.ndarray:
    out = np.full((len(grid), values.shape[1]), np.nan)
    j = np.searchsorted(ts, grid)  # first state at or after each grid time
    for k, tk in enumerate(grid):
        i = j[k]
        if i < len(ts) and abs(ts[i] - tk) <= tol:
            out[k] = values[i]
        elif i > 0 and abs(ts[i - 1] - tk) <= tol:
            out[k] = values[i - 1]
        elif 0 < i < len(ts) and ts[i] - ts[i - 1] <= gap:
            w = (tk - ts[i - 1]) / (ts[i] - ts[i - 1])
            out[k] = (1.0 - w) * values[i - 1] + w * values[i]
    return out
