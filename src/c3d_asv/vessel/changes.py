"""Timed changes of the vessel: the paper's test perturbations, and a change of the hull's drag.

Each change is applied once, at the first control step whose start time is at or after
``time_s`` (changes therefore act on control-period boundaries; at 10 Hz a change at 2.0 s acts
at exactly 2.0 s). A change alters the :class:`Configuration`, from which the simulator derives
the effective parameters.

Side names: ``"port"`` (left, +y) and ``"starboard"`` (right, -y); ``"left"`` and ``"right"`` are
accepted as aliases.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from c3d_asv.errors import ScenarioError
from c3d_asv.vessel._checks import check_number
from c3d_asv.vessel.params import VesselParams

__all__ = [
    "Configuration",
    "MotorEfficiency",
    "ThrusterAngle",
    "AddedLoad",
    "EngineTrim",
    "HullDrag",
    "TimedChange",
    "side_index",
    "CHANGE_KINDS",
]

_SIDES = {"port": 0, "left": 0, "starboard": 1, "right": 1}


def side_index(side: str, *, field_name: str = "side") -> int:
    """0 for port/left, 1 for starboard/right; ScenarioError otherwise."""
    try:
        return _SIDES[str(side).lower()]
    except KeyError:
        raise ScenarioError(
            f"{field_name}: must be one of port, starboard, left, right; got {side!r}"
        ) from None


@dataclass(frozen=True)
class Configuration:
    """The state of the vessel's hardware, changed by timed changes.

    Attributes
    ----------
    efficiency : tuple[float, float]
        Thrust multiplier per side (1 = nominal).
    angle_rad : tuple[float, float]
        Thruster (rudder) angle per side, rad, positive counter-clockwise seen from above.
    trim_rad : tuple[float, float]
        Engine trim (tilt up) per side, rad.
    loads : tuple[tuple[float, float, float], ...]
        Added point masses ``(mass kg, x m, y m)`` in the body frame.
    trim_drag_gain : float
        Extra surge drag on a trimmed engine's hull, as a fraction of that hull's share of
        the surge drag per unit ``sin(trim)`` (see :class:`EngineTrim`).
    drag_factor : tuple[float, float, float]
        Multipliers of the hull's damping in surge, sway and yaw (1 = nominal; see
        :class:`HullDrag` and :meth:`with_drag`).
    """

    efficiency: tuple[float, float] = (1.0, 1.0)
    angle_rad: tuple[float, float] = (0.0, 0.0)
    trim_rad: tuple[float, float] = (0.0, 0.0)
    loads: tuple[tuple[float, float, float], ...] = ()
    trim_drag_gain: float = 1.0
    drag_factor: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def rigid_body(self, params: VesselParams) -> VesselParams:
        """Parameters with the added loads folded into mass, CoG and inertia.

        A point mass m_l at (x_l, y_l) gives m' = m + m_l, r_g' = (m r_g + m_l r_l) / m' and
        Iz' = Iz + m_l (x_l^2 + y_l^2), all about the body origin (parallel-axis theorem).
        """
        m, xg, yg, iz = params.mass, params.xg, params.yg, params.izz
        for ml, xl, yl in self.loads:
            m_new = m + ml
            xg = (m * xg + ml * xl) / m_new
            yg = (m * yg + ml * yl) / m_new
            iz = iz + ml * (xl * xl + yl * yl)
            m = m_new
        return replace(params, mass=m, xg=xg, yg=yg, izz=iz)

    def with_drag(self, params: VesselParams) -> VesselParams:
        """Parameters with the hull-drag factors folded into the damping coefficients.

        With ``drag_factor`` = (f_u, f_v, f_r): x_u' = f_u x_u, x_uu' = f_u x_uu (N s/m,
        N s^2/m^2), y_v' = f_v y_v, y_vv' = f_v y_vv (N s/m, N s^2/m^2), n_r' = f_r n_r,
        n_rr' = f_r n_rr (N m s, N m s^2).
        """
        fu, fv, fr = self.drag_factor
        return replace(params, x_u=fu * params.x_u, x_uu=fu * params.x_uu, y_v=fv * params.y_v,
                       y_vv=fv * params.y_vv, n_r=fr * params.n_r, n_rr=fr * params.n_rr)

    def effective(self, params: VesselParams) -> VesselParams:
        """Parameters of the changed vessel: :meth:`rigid_body`, then :meth:`with_drag`."""
        return self.with_drag(self.rigid_body(params))


def _with_side(values: tuple[float, float], index: int, value: float) -> tuple[float, float]:
    out = list(values)
    out[index] = value
    return (out[0], out[1])


@dataclass(frozen=True)
class MotorEfficiency:
    """Scale one motor's thrust: :math:`T_{side} \\leftarrow \\text{factor} \\cdot T_{GLF}(a)`.

    Models a weak battery, a fouled propeller or a damaged motor (paper: right motor 1 -> 0.8).
    """

    time_s: float
    side: str
    factor: float
    kind: str = field(default="motor_efficiency", init=False)

    def __post_init__(self) -> None:
        check_number("changes.time_s", self.time_s, 0.0)
        side_index(self.side, field_name="changes.side")
        check_number("changes.factor", self.factor, 0.0, 2.0)

    def apply(self, config: Configuration) -> Configuration:
        i = side_index(self.side)
        return replace(config, efficiency=_with_side(config.efficiency, i, self.factor))


@dataclass(frozen=True)
class ThrusterAngle:
    """Turn one thruster about its engine joint by ``angle_deg`` (a bent or stuck rudder).

    The thrust vector becomes :math:`T(\\cos\\delta, \\sin\\delta)` and acts at the propeller
    point rotated about the engine joint, so it adds sway force and yaw moment
    (paper: right rudder 0 -> 18 deg).
    """

    time_s: float
    side: str
    angle_deg: float
    kind: str = field(default="thruster_angle", init=False)

    def __post_init__(self) -> None:
        check_number("changes.time_s", self.time_s, 0.0)
        side_index(self.side, field_name="changes.side")
        check_number("changes.angle_deg", self.angle_deg, -90.0, 90.0)

    def apply(self, config: Configuration) -> Configuration:
        i = side_index(self.side)
        return replace(config, angle_rad=_with_side(config.angle_rad, i, math.radians(self.angle_deg)))


@dataclass(frozen=True)
class AddedLoad:
    """Add a point mass ``mass_kg`` at body position ``(x_m, y_m)``.

    Mass, centre of gravity and yaw inertia change as in :meth:`Configuration.rigid_body`;
    the rigid-body Coriolis matrix follows (paper: 100 kg of boxes; lake: a 23 kg sandbag on
    the starboard side). Damping is kept (the draft change of a 16 ft catamaran with 100 kg
    is a few centimetres).
    """

    time_s: float
    mass_kg: float
    x_m: float = 0.0
    y_m: float = 0.0
    kind: str = field(default="added_load", init=False)

    def __post_init__(self) -> None:
        check_number("changes.time_s", self.time_s, 0.0)
        check_number("changes.mass_kg", self.mass_kg, 0.0, 1.0e5)
        check_number("changes.x_m", self.x_m, -50.0, 50.0)
        check_number("changes.y_m", self.y_m, -50.0, 50.0)

    def apply(self, config: Configuration) -> Configuration:
        return replace(config, loads=config.loads + ((self.mass_kg, self.x_m, self.y_m),))


@dataclass(frozen=True)
class EngineTrim:
    """Tilt one engine up by ``trim_deg``.

    Two effects, as the paper describes for its lake test (right trim 30 deg):
    the horizontal thrust shrinks to :math:`T\\cos\\phi`, and that pontoon sits deeper, so
    its surge drag grows: the hull carries half the surge drag, multiplied by
    :math:`1 + g \\sin\\phi` with ``Configuration.trim_drag_gain`` g = 1 by default (+50 % at
    30 deg). The extra drag acts on the hull's centreline (y = +-hull_y), so it also yaws the
    vessel toward the trimmed side.
    """

    time_s: float
    side: str
    trim_deg: float
    kind: str = field(default="engine_trim", init=False)

    def __post_init__(self) -> None:
        check_number("changes.time_s", self.time_s, 0.0)
        side_index(self.side, field_name="changes.side")
        check_number("changes.trim_deg", self.trim_deg, 0.0, 90.0)

    def apply(self, config: Configuration) -> Configuration:
        i = side_index(self.side)
        return replace(config, trim_rad=_with_side(config.trim_rad, i, math.radians(self.trim_deg)))


_DRAG_FACTORS = ("surge_factor", "sway_factor", "yaw_factor")
#: largest drag factor accepted: ten times the clean hull's drag in one axis
_DRAG_FACTOR_MAX = 10.0


@dataclass(frozen=True)
class HullDrag:
    """Multiply the hull's damping in surge, sway and/or yaw.

    The damping of Fossen's model, :math:`D(\\nu) = \\mathrm{diag}(x_u + x_{uu}|u|,\\;
    y_v + y_{vv}|v|,\\; n_r + n_{rr}|r|)` (on the velocity relative to the water), becomes

    .. math::

        D'(\\nu) = \\mathrm{diag}\\big(f_u (x_u + x_{uu}|u|),\\;
        f_v (y_v + y_{vv}|v|),\\; f_r (n_r + n_{rr}|r|)\\big)

    with :math:`f_u, f_v, f_r` = ``surge_factor``, ``sway_factor``, ``yaw_factor``
    (dimensionless; the coefficients keep their units, N s/m and N s^2/m^2 in surge and sway,
    N m s and N m s^2 in yaw). Both the linear and the quadratic term of an axis are scaled,
    so the drag grows by the same fraction at every speed. What the factors model:

    - ``surge_factor``: more resistance to going ahead or astern. A fouled hull (weed or
      barnacles raise the skin friction), a net or line wrapped round the hulls, a towed
      sensor or a drogue (sea anchor) on a line from the stern. At a constant thrust T the
      steady surge speed solves :math:`T = f_u (x_u u + x_{uu} u|u|)`.
    - ``sway_factor``: more resistance to moving sideways: a net or weed across the hulls,
      a towed cable dragged sideways.
    - ``yaw_factor``: more resistance to turning. A drogue astern resists the stern's
      sideways swing; a net between the hulls adds lateral area far from the centre.

    An extra engine-trim drag (:class:`EngineTrim`) is a fraction of the hull's surge drag and
    grows with it. Two hull-drag changes compose: their factors multiply. The model scales
    the diagonal only: the yaw moment of a drogue pulled sideways, and the shift of the
    drag's centre by a line on one hull, are not modelled.

    Parameters
    ----------
    time_s : float
        When the change acts, s (>= 0).
    surge_factor, sway_factor, yaw_factor : float
        Multipliers of the surge, sway and yaw damping, each finite in (0, 10]; 1 (the
        default) keeps that axis. At least one must differ from 1.

    Raises
    ------
    ScenarioError
        A factor outside (0, 10] or not a finite number, or all three equal to 1 (no change).

    Examples
    --------
    >>> drogue = HullDrag(time_s=70.0, surge_factor=3.0, yaw_factor=1.5)
    >>> drogue.apply(Configuration()).drag_factor
    (3.0, 1.0, 1.5)
    >>> drogue.apply(drogue.apply(Configuration())).drag_factor   # two drogues: factors multiply
    (9.0, 1.0, 2.25)
    """

    time_s: float
    surge_factor: float = 1.0
    sway_factor: float = 1.0
    yaw_factor: float = 1.0
    kind: str = field(default="hull_drag", init=False)

    def __post_init__(self) -> None:
        check_number("changes.time_s", self.time_s, 0.0)
        for name in _DRAG_FACTORS:
            check_number(f"changes.{name}", getattr(self, name), 0.0, _DRAG_FACTOR_MAX, lo_open=True)
        if all(getattr(self, name) == 1.0 for name in _DRAG_FACTORS):
            raise ScenarioError(
                "changes.surge_factor: at least one of surge_factor, sway_factor, yaw_factor must "
                "differ from 1 (all three are 1: the hull's drag does not change)"
            )

    def apply(self, config: Configuration) -> Configuration:
        fu, fv, fr = config.drag_factor
        return replace(config, drag_factor=(fu * self.surge_factor, fv * self.sway_factor,
                                            fr * self.yaw_factor))


TimedChange = MotorEfficiency | ThrusterAngle | AddedLoad | EngineTrim | HullDrag

CHANGE_KINDS: dict[str, type] = {
    "motor_efficiency": MotorEfficiency,
    "thruster_angle": ThrusterAngle,
    "added_load": AddedLoad,
    "engine_trim": EngineTrim,
    "hull_drag": HullDrag,
}


def pack(params: VesselParams, config: Configuration) -> np.ndarray:
    """Pack effective parameters for the compiled integrator (see :mod:`.dynamics`).

    Added loads are folded into the rigid body and the hull-drag factors into the damping
    (:meth:`Configuration.effective`).
    """
    rb = config.effective(params)
    m, xg, yg, iz = rb.mass, rb.xg, rb.yg, rb.izz
    M = np.array([[m, 0.0, -m * yg], [0.0, m, m * xg], [-m * yg, m * xg, iz]])
    Minv = np.linalg.inv(M)
    p = np.zeros(40)
    p[0:4] = (m, iz, xg, yg)
    p[4:10] = (rb.x_u, rb.x_uu, rb.y_v, rb.y_vv, rb.n_r, rb.n_rr)
    for side, sign in ((0, 1.0), (1, -1.0)):
        d = config.angle_rad[side]
        phi = config.trim_rad[side]
        px = params.engine_x - params.propeller_offset * math.cos(d)
        py = sign * params.engine_y - params.propeller_offset * math.sin(d)
        scale = config.efficiency[side] * math.cos(phi)
        p[10 + 4 * side: 14 + 4 * side] = (px, py, scale * math.cos(d), scale * math.sin(d))
        p[18 + side] = config.trim_drag_gain * math.sin(phi)
    p[20] = params.thrust_lag_s
    p[21] = params.hull_y
    p[22:25] = (params.wind_cx, params.wind_cy, params.wind_cn)
    p[25:34] = Minv.ravel()
    return p
