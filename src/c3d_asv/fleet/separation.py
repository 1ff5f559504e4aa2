"""Keeping the vessels of a fleet apart: a decentralised give-way rule over their goals.

The paper's future work extends C3D to several vessels. Each vessel keeps its own C3D (its own
model, detector and relearning); what they share is the water and the positions they broadcast
(as a fleet does by radio or AIS). Every control period each vessel applies the same rule to
what it hears, so no vessel waits for another's decision:

1. **Right of way.** A vessel within ``on_station_m`` of its goal holds station and never gives
   way (it cannot move off its station without losing it). Among vessels under way, the one
   listed first in the fleet file has right of way.
2. **Conflict.** Vessel ``i`` is in conflict with a vessel ``j`` that has right of way over it
   when, moving on with their present velocities over the next ``lookahead_s``, they would come
   closer than ``safety_radius_m`` (or are closer already). The closest approach of two points
   with relative position :math:`p` and relative velocity :math:`w` is at
   :math:`t^* = \\mathrm{clip}(-p \\cdot w / |w|^2, 0, T)`, at distance :math:`|p + w t^*|`.
3. **Giving way.** Against a vessel under way, ``i`` waits: it holds station where it is,
   at its own goal heading, moved sideways out of ``j``'s track (the segment from ``j`` to
   ``j``'s goal) to ``detour_factor`` safety radii if it stands closer to it than
   that. Against a vessel on station (which will not move), ``i`` goes round it: its goal becomes a
   point ``detour_factor`` safety radii from ``j``, square to ``i``'s line to its goal, on the
   side ``i`` is already on (and half that distance further along the line), until ``i`` has
   come abeam of ``j``.
   A vessel *restricted in its ability to manoeuvre* (a C3D vessel under its random-walk
   excitation, which follows no goal) has right of way over every other vessel, as in the
   collision regulations; the others keep ``detour_factor`` safety radii from it, waiting
   where they are or backing off along the line from it.
4. **Resuming.** When no conflict is predicted with ``clear_factor`` times the safety radius for
   ``clear_s`` seconds, ``i`` goes back to its goal. The wider radius and the delay keep the rule
   from switching at every period.

Measured: see :mod:`c3d_asv.fleet.run` and ``benchmarks/fleet.py``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from c3d_asv.errors import ScenarioError

__all__ = ["SeparationParams", "SeparationRule", "Order", "closest_approach"]


@dataclass(frozen=True)
class SeparationParams:
    """Settings of the give-way rule (the fleet file's ``[fleet]`` table).

    Parameters
    ----------
    safety_radius_m : float
        The distance two vessels' reference points should keep, m (> 0). Goals of two vessels
        must lie at least two safety radii apart.
    lookahead_s : float
        How far ahead conflicts are predicted at constant velocity, s (> 0).
    on_station_m : float
        A vessel this close to its goal holds station and keeps its right of way, m (> 0).
    clear_s : float
        How long a conflict must stay gone before a vessel resumes, s (>= 0).
    clear_factor : float
        A conflict is gone when the predicted closest approach exceeds this many safety
        radii (>= 1).
    detour_factor : float
        Wait points and detour points lie this many safety radii from the other vessel or its
        track (>= 1).
    enabled : bool
        False: every vessel goes straight to its goal (to measure what the rule does).
    """

    safety_radius_m: float = 6.0
    lookahead_s: float = 15.0
    on_station_m: float = 4.0
    clear_s: float = 3.0
    clear_factor: float = 1.25
    detour_factor: float = 1.5
    enabled: bool = True

    def __post_init__(self) -> None:
        for name, lo, lo_open in (("safety_radius_m", 0.0, True), ("lookahead_s", 0.0, True),
                                  ("on_station_m", 0.0, True), ("clear_s", 0.0, False),
                                  ("clear_factor", 1.0, False), ("detour_factor", 1.0, False)):
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
                and (v > lo if lo_open else v >= lo)
            if not ok:
                rel = ">" if lo_open else ">="
                raise ScenarioError(f"fleet.{name}: must be a finite number {rel} {lo:g}, got {v!r}")
        if not isinstance(self.enabled, bool):
            raise ScenarioError("fleet.enabled: must be true or false")


def closest_approach(p: np.ndarray, w: np.ndarray, horizon_s: float) -> float:
    """Closest distance over ``[0, horizon_s]`` of two points ``p`` apart (m) closing at ``w`` (m/s)."""
    ww = float(w @ w)
    t = 0.0 if ww < 1e-12 else min(max(-float(p @ w) / ww, 0.0), horizon_s)
    return float(np.hypot(*(p + w * t)))


@dataclass(frozen=True)
class Order:
    """What the rule tells one vessel this period.

    Attributes
    ----------
    goal : tuple[float, float, float]
        Where to go now, ``(x m, y m, psi rad)``: the vessel's own goal, a wait point or a
        detour point.
    kind : str
        ``"goal"``, ``"wait"`` or ``"detour"``.
    other : int or None
        The vessel given way to.
    along : tuple[float, float] or None
        For a detour: the unit direction of the vessel's line to its goal when the detour
        began; it has passed the other vessel once it is abeam of it on that line.
    """

    goal: tuple[float, float, float]
    kind: str = "goal"
    other: int | None = None
    along: tuple[float, float] | None = None


class SeparationRule:
    """The give-way rule for ``n`` vessels with the given goals (see the module docstring).

    Parameters
    ----------
    goals : sequence of (x m, y m, psi rad)
        Each vessel's goal, in priority order.
    params : SeparationParams

    Raises
    ------
    ScenarioError
        Two goals closer than two safety radii.

    Examples
    --------
    >>> rule = SeparationRule(goals=[(20.0, 0.0, 0.0), (0.0, 20.0, 0.0)], params=SeparationParams())
    >>> # vessel 0 heads east along y = 0, vessel 1 north along x = 0: they would meet at the origin
    >>> orders = rule.update(t=0.0, positions=[(-10.0, 0.0), (0.0, -10.0)],
    ...                      velocities=[(1.0, 0.0), (0.0, 1.0)])
    >>> orders[0].kind, orders[1].kind, orders[1].other
    ('goal', 'wait', 0)
    """

    def __init__(self, *, goals: Sequence[Sequence[float]], params: SeparationParams = SeparationParams()) -> None:
        if not isinstance(params, SeparationParams):
            raise ScenarioError(f"fleet: expected SeparationParams, got {type(params).__name__}")
        self.params = params
        self.goals = [tuple(float(x) for x in g) for g in goals]
        r = params.safety_radius_m
        for i in range(len(self.goals)):
            for j in range(i):
                d = math.hypot(self.goals[i][0] - self.goals[j][0], self.goals[i][1] - self.goals[j][1])
                if d < 2.0 * r:
                    raise ScenarioError(f"vessels.{i}.goal: {d:.2f} m from the goal of vessel {j}; goals must "
                                        f"lie at least 2 * fleet.safety_radius_m = {2.0 * r:g} m apart")
        self.reset()

    def reset(self) -> None:
        """Every vessel to its own goal."""
        self.orders = [Order(goal=g) for g in self.goals]
        self._clear_since = [math.nan] * len(self.goals)
        self._restricted = [False] * len(self.goals)

    # ------------------------------------------------------------------ the rule
    def update(self, *, t: float, positions: Sequence[Sequence[float]],
               velocities: Sequence[Sequence[float]], restricted: Sequence[bool] | None = None) -> list[Order]:
        """This period's orders.

        Parameters
        ----------
        t : float
            Time, s.
        positions, velocities : sequence of (2,)
            Every vessel's position (m) and velocity over ground (m/s), in the world frame. A
            vessel whose position is not finite (a lost fix) keeps its order and is not taken
            into account by the others this period.
        restricted : sequence of bool, optional
            Vessels restricted in their ability to manoeuvre (see the module docstring).
        """
        p = self.params
        n = len(self.goals)
        pos = np.asarray(positions, dtype=float).reshape(n, 2)
        vel = np.asarray(velocities, dtype=float).reshape(n, 2)
        vel = np.where(np.isfinite(vel), vel, 0.0)
        known = np.all(np.isfinite(pos), axis=1)
        self._restricted = [False] * n if restricted is None else [bool(x) for x in restricted]
        if not p.enabled:
            return self.orders
        on_station = [bool(known[i]) and math.hypot(pos[i, 0] - self.goals[i][0], pos[i, 1] - self.goals[i][1])
                      < p.on_station_m for i in range(n)]
        for i in range(n):
            if not known[i] or self._restricted[i]:
                continue
            if on_station[i] and self.orders[i].kind == "goal":
                continue
            current = self.orders[i]
            conflict = None
            for j in range(len(self.goals)):
                if j == i or not known[j] or not self._has_way(j, i, on_station):
                    continue
                radius = p.safety_radius_m * (p.clear_factor if current.other == j else 1.0)
                if closest_approach(pos[i] - pos[j], vel[i] - vel[j], p.lookahead_s) < radius:
                    conflict = j
                    break
            if current.kind == "detour" and conflict is None and current.along is not None:
                if float((pos[i] - pos[current.other]) @ np.asarray(current.along)) < 0.0:
                    conflict = current.other         # not yet abeam of the vessel it goes round
            if conflict is not None:
                self._clear_since[i] = math.nan
                if current.other != conflict or current.kind == "goal":
                    self.orders[i] = self._give_way(i, conflict, pos, on_station[conflict])
                continue
            if current.kind == "goal":
                continue
            if not math.isfinite(self._clear_since[i]):
                self._clear_since[i] = float(t)
            if float(t) - self._clear_since[i] >= p.clear_s - 1e-9:
                self.orders[i] = Order(goal=self.goals[i])
                self._clear_since[i] = math.nan
        return self.orders

    def _has_way(self, j: int, i: int, on_station: list[bool]) -> bool:
        """Whether vessel ``j`` has right of way over vessel ``i``."""
        if self._restricted[j] != self._restricted[i]:
            return self._restricted[j]
        if on_station[j] != on_station[i]:
            return on_station[j]
        return j < i

    def _give_way(self, i: int, j: int, pos: np.ndarray, j_on_station: bool) -> Order:
        p = self.params
        far = p.detour_factor * p.safety_radius_m
        psi = self.goals[i][2]
        if self._restricted[j]:                 # keep clear of it: wait here, or back off along the line from it
            off = pos[i] - pos[j]
            dist = float(np.hypot(*off))
            hold = pos[i] if dist >= far else pos[j] + (off / dist if dist > 1e-9 else np.array([1.0, 0.0])) * far
            return Order(goal=(float(hold[0]), float(hold[1]), psi), kind="wait", other=j)
        if j_on_station:                        # go round it, on the side i is already on
            d = np.array(self.goals[i][:2]) - pos[i]
            n = float(np.hypot(*d))
            d = d / n if n > 1e-9 else np.array([1.0, 0.0])
            side = np.array([-d[1], d[0]])
            if float((pos[i] - pos[j]) @ side) < 0.0:
                side = -side
            w = pos[j] + far * side + 0.5 * far * d   # a little past abeam: it is passed on the way
            return Order(goal=(float(w[0]), float(w[1]), psi), kind="detour", other=j,
                         along=(float(d[0]), float(d[1])))
        hold = pos[i].copy()                    # wait here, out of j's track
        a, b = pos[j], np.array(self.goals[j][:2])
        ab = b - a
        L2 = float(ab @ ab)
        s = 0.0 if L2 < 1e-12 else min(max(float((hold - a) @ ab) / L2, 0.0), 1.0)
        foot = a + s * ab
        off = hold - foot
        dist = float(np.hypot(*off))
        if dist < far:
            if dist < 1e-9:                     # on the track: step to its starboard side
                n = float(np.sqrt(L2))
                off = np.array([ab[1], -ab[0]]) / n if n > 1e-9 else np.array([0.0, 1.0])
                dist = 1.0
            hold = foot + off / dist * far
        return Order(goal=(float(hold[0]), float(hold[1]), psi), kind="wait", other=j)
