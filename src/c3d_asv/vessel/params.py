"""Frozen vessel parameter sets; the WAM-V 16 preset as VRX models it.

Every value below is sourced from VRX's ``wamv_base.urdf.xacro``, ``usv_gazebo_dynamics_plugin``
and ``wamv_gazebo_thruster_config.xacro`` (Gazebo Classic, 1.x releases), except where marked
*choice*, with the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from c3d_asv.errors import ScenarioError
from c3d_asv.vessel._checks import check_number

__all__ = ["GLFCurve", "ThrustCurve", "VesselParams", "OVERRIDE_RANGES", "wamv16", "PRESETS"]


@dataclass(frozen=True)
class GLFCurve:
    """One branch of VRX's generalised logistic thrust mapping (``mappingType`` 1).

    .. math:: T(x) = A + \\frac{K - A}{(C + e^{-B (x - M)})^{1/\\nu}}
    """

    a: float
    k: float
    b: float
    nu: float
    c: float
    m: float

    def __call__(self, x: np.ndarray | float) -> np.ndarray | float:
        return self.a + (self.k - self.a) / (self.c + np.exp(-self.b * (x - self.m))) ** (1.0 / self.nu)


@dataclass(frozen=True)
class ThrustCurve:
    """Static map from a thruster command in [-1, 1] to thrust, N.

    Parameters
    ----------
    forward, reverse : GLFCurve
        Branches used for ``cmd > 0.01`` and ``cmd <= 0.01``.
    max_forward_n, max_reverse_n : float
        Saturation, N (VRX: 250 and -100).
    """

    forward: GLFCurve = GLFCurve(0.01, 59.82, 5.0, 0.38, 0.56, 0.28)
    reverse: GLFCurve = GLFCurve(-199.13, -0.09, 8.84, 5.34, 0.99, -0.57)
    max_forward_n: float = 250.0
    max_reverse_n: float = -100.0

    def __post_init__(self) -> None:
        for name, sign in (("max_forward_n", 1.0), ("max_reverse_n", -1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or not 0.0 <= sign * v <= 1e7:
                allowed = "[0, 1e7]" if sign > 0 else "[-1e7, 0]"
                raise ScenarioError(f"ThrustCurve.{name}: must be a finite number in {allowed} N, got {v!r}")

    def thrust(self, cmd: np.ndarray | float) -> np.ndarray:
        """Thrust for a command (clipped to [-1, 1]), N."""
        x = np.clip(np.asarray(cmd, dtype=float), -1.0, 1.0)
        fwd = np.minimum(self.forward(x), self.max_forward_n)
        rev = np.maximum(self.reverse(x), self.max_reverse_n)
        return np.where(x > 0.01, fwd, rev)

    def scaled(self, *, forward_n: float, reverse_n: float) -> "ThrustCurve":
        """The same shape for another motor: thrust ``forward_n`` at command +1 and
        ``-reverse_n`` at command -1, N.

        Each branch (its levels ``a``, ``k`` and its saturation) is multiplied by the ratio of
        the new to the present thrust at full command, so the curve keeps its dead band and its
        S-shape; a user with a measured curve of another form can pass their own plant.

        Parameters
        ----------
        forward_n : float
            Thrust at command +1, N (> 0).
        reverse_n : float
            Magnitude of the thrust at command -1, N (>= 0; 0 for a motor that cannot reverse).

        Raises
        ------
        ScenarioError
            A value outside its range.
        """
        check_number("vessel.thrust.forward_n", forward_n, 1e-6, 1e6)
        check_number("vessel.thrust.reverse_n", reverse_n, 0.0, 1e6)
        full_fwd, full_rev = float(self.thrust(1.0)), -float(self.thrust(-1.0))
        if not (full_fwd > 0.0 and full_rev > 0.0):
            raise ScenarioError("vessel.thrust: the curve to scale gives no thrust at full command "
                                f"(forward {full_fwd:g} N, reverse {-full_rev:g} N)")
        fs = forward_n / full_fwd
        rs = reverse_n / full_rev
        f, r = self.forward, self.reverse
        return ThrustCurve(
            forward=replace(f, a=f.a * fs, k=f.k * fs),
            reverse=replace(r, a=r.a * rs, k=r.k * rs),
            max_forward_n=self.max_forward_n * fs,
            max_reverse_n=self.max_reverse_n * rs,
        )

    def as_array(self) -> np.ndarray:
        """Coefficients packed for the compiled integrator (14 floats)."""
        f, r = self.forward, self.reverse
        return np.array(
            [f.a, f.k, f.b, f.nu, f.c, f.m, r.a, r.k, r.b, r.nu, r.c, r.m,
             self.max_forward_n, self.max_reverse_n],
            dtype=float,
        )


@dataclass(frozen=True)
class VesselParams:
    """3-DOF rigid-body, damping and propulsion parameters of a twin-thruster vessel.

    Body frame: x forward, y to port, z up (right-handed, as VRX); yaw rate r counter-clockwise.

    Parameters
    ----------
    name : str
        Preset name.
    mass : float
        Rigid-body mass m, kg.
    izz : float
        Yaw moment of inertia about the body origin, kg m^2 (Fossen's :math:`I_z` in M_RB).
    xg, yg : float
        Centre of gravity in the body frame, m.
    x_u, x_uu, y_v, y_vv, n_r, n_rr : float
        Linear (N s/m, N m s) and quadratic (N s^2/m^2, N m s^2) damping coefficients, entered
        positive: :math:`D(\\nu) = diag(x_u + x_{uu}|u|, y_v + y_{vv}|v|, n_r + n_{rr}|r|)`.
    engine_x, engine_y : float
        Engine (steering) joint of the port thruster, m; the starboard one is at
        ``(engine_x, -engine_y)``.
    propeller_offset : float
        Distance from the engine joint aft to the propeller, where thrust acts, m.
    curve : ThrustCurve
        Command-to-thrust map.
    input_delay_s : float
        Transport delay between a command and the start of its thrust, s.
    thrust_lag_s : float
        Time constant of the first-order thrust lag (motor spin-up), s.
    hull_y : float
        Lateral position of each hull's centreline, m (used by the trim change).
    wind_cx, wind_cy, wind_cn : float
        VRX wind coefficients: :math:`X = c_x V_x |V_x|`, :math:`Y = c_y V_y|V_y|`,
        :math:`N = -2 c_n V_x V_y` (N per (m/s)^2).
    waterline_length : float
        Length used by the wave-drift force, m.
    """

    name: str = "custom"
    mass: float = 258.0
    izz: float = 704.1
    xg: float = -0.286
    yg: float = 0.0
    x_u: float = 51.3
    x_uu: float = 72.4
    y_v: float = 40.0
    y_vv: float = 0.0
    n_r: float = 400.0
    n_rr: float = 0.0
    engine_x: float = -2.373776
    engine_y: float = 1.027135
    propeller_offset: float = 0.278156
    curve: ThrustCurve = field(default_factory=ThrustCurve)
    input_delay_s: float = 0.4
    thrust_lag_s: float = 0.25
    hull_y: float = 1.027135
    wind_cx: float = 0.5
    wind_cy: float = 0.5
    wind_cn: float = 0.33
    waterline_length: float = 4.9

    def __post_init__(self) -> None:
        positive = ("mass", "izz", "waterline_length")
        nonneg = ("x_u", "x_uu", "y_v", "y_vv", "n_r", "n_rr", "input_delay_s", "thrust_lag_s",
                  "propeller_offset", "hull_y", "wind_cx", "wind_cy", "wind_cn")
        for name in positive + nonneg:
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ScenarioError(f"vessel.{name}: must be a finite number, got {value!r}")
            if name in positive and value <= 0:
                raise ScenarioError(f"vessel.{name}: must be > 0, got {value!r}")
            if name in nonneg and value < 0:
                raise ScenarioError(f"vessel.{name}: must be >= 0, got {value!r}")
        for name in ("xg", "yg", "engine_x", "engine_y"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ScenarioError(f"vessel.{name}: must be a finite number, got {value!r}")
        # M_RB must be positive definite: Iz > m (xg^2 + yg^2) (Iz about the origin).
        arm = math.hypot(self.xg, self.yg)
        if self.izz <= self.mass * arm * arm:
            raise ScenarioError(
                "vessel.izz: must exceed mass * (xg^2 + yg^2) (inertia about the body origin)"
            )

    def with_overrides(self, **values: float) -> "VesselParams":
        """A copy with some fields replaced, each checked against :data:`OVERRIDE_RANGES`
        (unknown names or values out of range raise ScenarioError naming the field and the range)."""
        known = set(self.__dataclass_fields__)
        for key in values:
            if key not in known or key in ("curve", "name"):
                raise ScenarioError(f"vessel.overrides.{key}: unknown parameter; allowed: "
                                    + ", ".join(sorted(known - {'curve', 'name'})))
        for key, value in values.items():
            lo, hi = OVERRIDE_RANGES[key]
            check_number(f"vessel.overrides.{key}", value, lo, hi)
        length = values.get("waterline_length", self.waterline_length)
        for name in ("xg", "yg", "engine_x", "engine_y"):  # a point on the hull
            value = values.get(name)
            if value is not None and not abs(value) <= length:
                raise ScenarioError(f"vessel.overrides.{name}: must lie within the waterline length of the body "
                                    f"origin, |{name}| <= {length:g} m, got {value!r}")
        return replace(self, **values)


#: Allowed range of each ``[vessel] overrides`` field, SI units: from a 0.5 kg model boat to a
#: 1000 t vessel, damping up to 10^7, delays and lags up to 10 s (a scenario file's values; the
#: rigid body a change makes, a load added, may leave them).
OVERRIDE_RANGES: dict[str, tuple[float, float]] = {
    "mass": (0.5, 1e6), "izz": (1e-3, 1e9),
    "xg": (-500.0, 500.0), "yg": (-500.0, 500.0), "engine_x": (-500.0, 500.0), "engine_y": (-500.0, 500.0),
    **{k: (0.0, 1e7) for k in ("x_u", "x_uu", "y_v", "y_vv", "n_r", "n_rr")},
    "propeller_offset": (0.0, 50.0), "input_delay_s": (0.0, 10.0), "thrust_lag_s": (0.0, 10.0),
    "hull_y": (0.0, 100.0), "wind_cx": (0.0, 1e4), "wind_cy": (0.0, 1e4), "wind_cn": (0.0, 1e4),
    "waterline_length": (0.2, 500.0),
}


def wamv16() -> VesselParams:
    """The WAM-V 16 in VRX's "H" thruster configuration.

    Mass and inertia (*choice*): Gazebo moves the hull, batteries, engines and propellers as
    one rigid assembly, so the preset uses the whole H-configuration: m = 258 kg,
    CoG at x = -0.286 m, Iz about the CoG 683 kg m^2, hence about the body origin
    683 + 258 * 0.286^2 = 704.1 kg m^2. Added mass is zero in VRX. Drag terms are VRX 1.x's.

    Thrust lag (*choice*): VRX has no motor dynamics, but the C3D paper identified a second
    (thruster) pole on the real boat. A trolling motor spins up in a few tenths of a second;
    0.25 s puts the pole at 0.64 Hz, above the vessel's surge pole (about 0.05-0.1 Hz) and
    below the 5 Hz Nyquist rate of the 10 Hz loop, as in the paper's Bode plot.
    Input delay: 0.4 s, the paper's measured value.
    """
    return VesselParams(name="wamv16")


PRESETS = {"wamv16": wamv16}
