"""Wind, wave drift and current acting on the vessel.

Directions are ENU degrees, the way the wind/waves/current go *toward* (VRX's convention):
0 = toward east, 90 = toward north. "Wind from the south-west" is therefore direction 45.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from c3d_asv.errors import ScenarioError
from c3d_asv.vessel._checks import check_number

__all__ = ["Wind", "WaveDrift", "Current", "Environment", "WATER_DENSITY", "GRAVITY"]

WATER_DENSITY = 1000.0  # fresh water (the paper's lake), kg/m^3
GRAVITY = 9.81  # m/s^2


@dataclass(frozen=True)
class Wind:
    """VRX wind: a mean speed plus an Ornstein-Uhlenbeck gust, constant direction.

    Per physics step dt (VRX ``usv_gazebo_wind_plugin``):

    .. math:: v \\mathrel{+}= \\frac{1}{\\tau}\\left(-v + K\\frac{\\sqrt{2\\tau}}{\\sqrt{dt}} n\\right) dt,
              \\quad V = \\bar V + v, \\quad n \\sim N(0, 1)

    so the gust's stationary standard deviation is about K. With true wind :math:`V_r` in the
    body frame, :math:`X = c_x V_{rx}|V_{rx}|`, :math:`Y = c_y V_{ry}|V_{ry}|`,
    :math:`N = -2 c_n V_{rx} V_{ry}` (coefficients in :class:`~c3d_asv.vessel.params.VesselParams`).

    Parameters
    ----------
    speed_mps : float
        Mean wind speed, m/s.
    direction_deg : float
        Direction the wind blows toward, ENU degrees.
    gust_std_mps : float
        K, the gust's standard deviation, m/s.
    gust_tau_s : float
        Gust time constant, s.
    """

    speed_mps: float = 0.0
    direction_deg: float = 0.0
    gust_std_mps: float = 0.0
    gust_tau_s: float = 2.0

    def __post_init__(self) -> None:
        check_number("environment.wind.speed_mps", self.speed_mps, 0.0, 60.0)
        check_number("environment.wind.direction_deg", self.direction_deg, -360.0, 360.0)
        check_number("environment.wind.gust_std_mps", self.gust_std_mps, 0.0, 30.0)
        check_number("environment.wind.gust_tau_s", self.gust_tau_s, 1e-3, 1e4)


@dataclass(frozen=True)
class WaveDrift:
    """Mean second-order wave-drift force (an addition: VRX waves push nothing horizontally).

    For regular waves of amplitude a, the mean drift force on a body of length L is
    :math:`F = \\tfrac12 \\rho g a^2 L c_d` (Faltinsen; Fossen's handbook, ch. 10), with
    :math:`c_d \\in [0, 1]` the reflection coefficient (1 for a wall, small for slender
    hulls). It pushes along the wave direction, in the world frame, with no yaw moment.
    Turn it off with ``enabled = false`` to match VRX exactly.

    Parameters
    ----------
    enabled : bool
        Whether the force acts.
    amplitude_m : float
        Wave amplitude a, m.
    direction_deg : float
        Direction the waves travel toward, ENU degrees.
    drift_coefficient : float
        :math:`c_d`, dimensionless.
    """

    enabled: bool = False
    amplitude_m: float = 0.0
    direction_deg: float = 0.0
    drift_coefficient: float = 0.2

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ScenarioError(f"environment.waves.enabled: must be true or false, got {self.enabled!r}")
        check_number("environment.waves.amplitude_m", self.amplitude_m, 0.0, 5.0)
        check_number("environment.waves.direction_deg", self.direction_deg, -360.0, 360.0)
        check_number("environment.waves.drift_coefficient", self.drift_coefficient, 0.0, 1.0)

    def force(self, *, length_m: float) -> tuple[float, float]:
        """World-frame drift force ``(F_east, F_north)``, N."""
        if not self.enabled:
            return (0.0, 0.0)
        f = 0.5 * WATER_DENSITY * GRAVITY * self.amplitude_m**2 * length_m * self.drift_coefficient
        d = math.radians(self.direction_deg)
        return (f * math.cos(d), f * math.sin(d))


@dataclass(frozen=True)
class Current:
    """A water current: constant, or slowly varying about its mean.

    Damping acts on the velocity relative to the water, :math:`\\nu_r = \\nu - R(\\psi)^T v_c`
    (an irrotational current; Fossen's handbook, sec. 10.3).

    Parameters
    ----------
    speed_mps : float
        Mean current speed, m/s.
    direction_deg : float
        Direction the current flows toward, ENU degrees.
    variation_std_mps : float
        Standard deviation of a first-order Gauss-Markov variation of each world component,
        m/s (0 = constant current).
    variation_tau_s : float
        Time constant of that variation, s.
    """

    speed_mps: float = 0.0
    direction_deg: float = 0.0
    variation_std_mps: float = 0.0
    variation_tau_s: float = 60.0

    def __post_init__(self) -> None:
        check_number("environment.current.speed_mps", self.speed_mps, 0.0, 5.0)
        check_number("environment.current.direction_deg", self.direction_deg, -360.0, 360.0)
        check_number("environment.current.variation_std_mps", self.variation_std_mps, 0.0, 5.0)
        check_number("environment.current.variation_tau_s", self.variation_tau_s, 1e-3, 1e6)

    def mean(self) -> tuple[float, float]:
        """Mean world velocity ``(east, north)``, m/s."""
        d = math.radians(self.direction_deg)
        return (self.speed_mps * math.cos(d), self.speed_mps * math.sin(d))


@dataclass(frozen=True)
class Environment:
    """Everything outside the vessel that pushes it."""

    wind: Wind = field(default_factory=Wind)
    waves: WaveDrift = field(default_factory=WaveDrift)
    current: Current = field(default_factory=Current)
