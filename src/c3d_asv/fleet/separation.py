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
   where ``j`` is going now: its goal, waypoint or wait point) to ``detour_factor`` safety
   radii if it stands closer to it than that. Against a vessel on station (which will not move), ``i`` goes round it: on the side
   ``i`` is already on, along a circle about ``j``'s goal of ``clear_factor`` safety radii
   (plus ``j``'s distance from its goal when the detour began), through waypoints 15 %
   outside it, each at least 45 deg further round than the last (and no nearer than the
   tangent from where ``i`` is), until ``i``'s straight line to its goal keeps
   ``clear_factor`` safety radii from ``j``'s goal.
   A vessel *restricted in its ability to manoeuvre* (a C3D vessel under its random-walk
   excitation, which follows no goal) has right of way over every other vessel, as in the
   collision regulations; the others keep ``detour_factor`` safety radii from it, waiting
   where they are or backing off along the line from it.
   A waiting vessel that ``j`` comes within a safety radius of all the same (its track bends,
   or the waiting vessel drifts) backs off to ``detour_factor`` safety radii from ``j``.
   Whatever the right of way, a vessel under way that is within a safety radius of another
   and closing on it stops where it is until the other has drawn away.
4. **Resuming.** When no conflict is predicted with ``clear_factor`` times the safety radius for
   ``clear_s`` seconds, ``i`` goes back to its goal. The wider radius and the delay keep the rule
   from switching at every period.

Measured: see :mod:`c3d_asv.fleet.run` and ``benchmarks/fleet.py``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from c3d_asv.errors import ScenarioError
from c3d_asv.vessel._checks import check_number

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
        radii (>= 1); a detour circles the vessel passed at this many safety radii.
    detour_factor : float
        Wait points lie this many safety radii from the other vessel's track, or from a vessel
        restricted in its ability to manoeuvre (>= 1).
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
            check_number(f"fleet.{name}", getattr(self, name), lo, lo_open=lo_open)
        if not isinstance(self.enabled, bool):
            raise ScenarioError("fleet.enabled: must be true or false")


def closest_approach(p: np.ndarray, w: np.ndarray, *, horizon_s: float) -> float:
    """Closest distance of two vessels moving on at constant velocity (rule 2 of the module).

    Parameters
    ----------
    p : ndarray (2,)
        Position of one relative to the other, m.
    w : ndarray (2,)
        Velocity of one relative to the other, m/s.
    horizon_s : float
        How far ahead, s.

    Returns
    -------
    float
        :math:`|p + w t^*|` with :math:`t^* = \\mathrm{clip}(-p \\cdot w / |w|^2, 0, T)`, m.
    """
    ww = float(w @ w)
    t = 0.0 if ww < 1e-12 else min(max(-float(p @ w) / ww, 0.0), horizon_s)
    return float(np.hypot(*(p + w * t)))


#: A detour's waypoints lie this far outside its circle (relative to the radius).
_OUTSIDE = 1.15
#: A detour moves on to its next waypoint within this many safety radii of the present one.
_ADVANCE = 0.5
#: Waypoints of a detour lie at least this far round from the last, rad (45 deg: the chord of
#: the outer circle keeps 1.15 cos(22.5 deg) = 1.06 radii from the centre).
_STEP = math.pi / 4


def _segment_foot(c, a, b) -> np.ndarray:
    """The point of the segment ``a``-``b`` nearest to point ``c``."""
    c, a, b = (np.asarray(x, dtype=float) for x in (c, a, b))
    ab = b - a
    L2 = float(ab @ ab)
    s = 0.0 if L2 < 1e-12 else min(max(float((c - a) @ ab) / L2, 0.0), 1.0)
    return a + s * ab


def _segment_distance(c, a, b) -> float:
    """Distance of point ``c`` from the segment ``a``-``b``, m."""
    return float(np.hypot(*(np.asarray(c, dtype=float) - _segment_foot(c, a, b))))


def _waypoint(p, circle, psi: float) -> tuple[float, float, float]:
    """The next waypoint round ``circle = (cx, cy, radius, turn)`` from ``p`` (a position or the
    last waypoint): 15 % outside the circle, at the tangent from ``p`` but at least
    :data:`_STEP` further round (a chord of the outer circle that long stays outside the circle)."""
    cx, cy, radius, turn = circle
    vx, vy = float(p[0]) - cx, float(p[1]) - cy
    dist = math.hypot(vx, vy)
    phi = math.atan2(vy, vx) if dist > 1e-9 else 0.0
    theta = phi + turn * max(_STEP, math.acos(min(1.0, radius / dist)) if dist > 1e-9 else 0.0)
    r = _OUTSIDE * radius
    return (cx + r * math.cos(theta), cy + r * math.sin(theta), float(psi))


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
    circle : tuple[float, float, float, float] or None
        For a detour: the centre (x m, y m) and radius (m) of the circle it follows, and the
        way round (+1 counter-clockwise, -1 clockwise).
    """

    goal: tuple[float, float, float]
    kind: str = "goal"
    other: int | None = None
    circle: tuple[float, float, float, float] | None = None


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
                if closest_approach(pos[i] - pos[j], vel[i] - vel[j], horizon_s=p.lookahead_s) < radius:
                    conflict = j
                    break
            close = self._closest_closing(i, pos, vel, known)
            if close is not None and conflict is None:          # too close, whoever has right of way
                if current.kind != "wait" or current.other != close:
                    self.orders[i] = Order(goal=(float(pos[i][0]), float(pos[i][1]), self.goals[i][2]),
                                           kind="wait", other=close)
                self._clear_since[i] = math.nan
                continue
            if current.kind == "detour" and conflict is None and current.circle is not None:
                cx, cy = current.circle[0], current.circle[1]
                if _segment_distance((cx, cy), pos[i], self.goals[i][:2]) < p.clear_factor * p.safety_radius_m:
                    conflict = current.other         # the straight line to its goal still passes it
            if conflict is not None:
                self._clear_since[i] = math.nan
                if current.other != conflict or current.kind == "goal" or \
                        current.kind == "wait" and on_station[conflict] and not self._restricted[conflict]:
                    # a new conflict, or the vessel waited for has reached its station: go round it
                    self.orders[i] = self._give_way(i, conflict, pos, on_station[conflict])
                elif current.kind == "detour" and math.dist(pos[i], current.goal[:2]) < _ADVANCE * p.safety_radius_m:
                    self.orders[i] = replace(current, goal=_waypoint(current.goal, current.circle, current.goal[2]))
                elif current.kind == "wait" and math.dist(pos[i], pos[conflict]) < p.safety_radius_m:
                    self.orders[i] = self._back_off(i, conflict, pos, current)   # it came close after all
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

    def _closest_closing(self, i: int, pos: np.ndarray, vel: np.ndarray, known: np.ndarray) -> int | None:
        """The nearest vessel within a safety radius that ``i`` is moving toward, if any."""
        best, best_d = None, self.params.safety_radius_m
        for k in range(len(self.goals)):
            if k == i or not known[k]:
                continue
            d = math.dist(pos[i], pos[k])
            if d < best_d and float((pos[k] - pos[i]) @ (vel[i] - vel[k])) > 0.0:
                best, best_d = k, d
        return best

    def _back_off(self, i: int, j: int, pos: np.ndarray, current: Order) -> Order:
        """A wait point ``detour_factor`` safety radii from ``j``, on the line from it through ``i``
        (``current`` if that moves it by less than a quarter of a safety radius)."""
        p = self.params
        off = pos[i] - pos[j]
        dist = float(np.hypot(*off))
        far = p.detour_factor * p.safety_radius_m
        hold = pos[j] + (off / dist if dist > 1e-9 else np.array([1.0, 0.0])) * far
        if math.dist(hold, current.goal[:2]) < 0.25 * p.safety_radius_m:
            return current
        return Order(goal=(float(hold[0]), float(hold[1]), current.goal[2]), kind="wait", other=j)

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
            c = np.asarray(self.goals[j][:2])
            d = np.asarray(self.goals[i][:2]) - pos[i]
            cross = float(d[0] * (c[1] - pos[i][1]) - d[1] * (c[0] - pos[i][0]))
            radius = p.clear_factor * p.safety_radius_m + float(np.hypot(*(pos[j] - c)))
            circle = (float(c[0]), float(c[1]), radius, 1.0 if cross >= 0.0 else -1.0)
            return Order(goal=_waypoint(pos[i], circle, psi), kind="detour", other=j, circle=circle)
        hold = pos[i].copy()                    # wait here, out of j's track (to where j is going now)
        a, b = pos[j], np.array(self.orders[j].goal[:2])
        foot = _segment_foot(hold, a, b)
        off = hold - foot
        dist = float(np.hypot(*off))
        if dist < far:
            if dist < 1e-9:                     # on the track: step to its starboard side
                ab = b - a
                n = float(np.hypot(*ab))
                off = np.array([ab[1], -ab[0]]) / n if n > 1e-9 else np.array([0.0, 1.0])
                dist = 1.0
            hold = foot + off / dist * far
        return Order(goal=(float(hold[0]), float(hold[1]), psi), kind="wait", other=j)
