"""The vessel state from a GPS fix, a GPS velocity and an IMU (pure, no ROS needed).

Inputs (VRX's sensor topics): ``sensor_msgs/NavSatFix`` (latitude, longitude, deg),
``geometry_msgs/Vector3Stamped`` GPS velocity (east, north, up, m/s: the world ENU frame) and
``sensor_msgs/Imu`` (orientation quaternion in ENU, angular velocity in the body frame).

Position. Latitude and longitude become local east / north metres around a *datum*
:math:`(\\varphi_0, \\lambda_0)` (the first fix, or one given) on the local tangent plane with
the equirectangular approximation on the WGS 84 ellipsoid,

.. math:: x = (\\lambda - \\lambda_0)\\, N(\\varphi_0) \\cos\\varphi_0, \\qquad
          y = (\\varphi - \\varphi_0)\\, M(\\varphi_0),

with the meridian radius :math:`M = a(1-e^2)/(1-e^2\\sin^2\\varphi_0)^{3/2}` and the prime
vertical radius :math:`N = a/(1-e^2\\sin^2\\varphi_0)^{1/2}` (angles in rad). Its error grows
with the square of the distance from the datum: about 2 mm at 100 m and 0.2 m at 1 km at
mid latitudes (the curvature of the Earth and the change of :math:`\\cos\\varphi` across the
patch), so it suits station keeping within a few hundred metres of the datum; altitude is
ignored (planar motion). Far from the datum, set a nearer one.

Heading and yaw rate. :math:`\\psi` is the ENU yaw of the IMU orientation, :math:`r` the
IMU's angular velocity about body z.

Body velocity. The GPS world velocity rotated into the body with the IMU heading,
:math:`u = \\cos\\psi\\,v_E + \\sin\\psi\\,v_N`, :math:`v = -\\sin\\psi\\,v_E + \\cos\\psi\\,v_N`
(the inverse of the kinematics of paper eq. (1)).

Fusion (:class:`GpsImuFusion`). A state is formed each time all three streams have delivered
a message since the last state (the slowest stream sets the rate; with one stamp per period
for all three, as from the simulator frontseat, one state per period). Its stamp is the
newest of the three. A message not newer than the previous one of its stream yields a state
stamped with that message's time, which the fail-safe (:mod:`c3d_asv.ros.gate`) rejects as
out of order; streams more than ``max_spread_s`` apart yield a state stamped with the
oldest, which the fail-safe rejects as delayed; non-finite values pass through to be
rejected as non-finite. A stream that stops (e.g. the GPS) stops the states: after the
timeout the node is in fail-safe (``stale``).
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass

import numpy as np

from c3d_asv.errors import C3DInputError
from c3d_asv.ros.convert import body_from_world, yaw_from_quaternion

__all__ = ["WGS84_A", "WGS84_E2", "Datum", "local_from_geodetic", "geodetic_from_local", "GpsImuFusion",
           "STATE_SOURCES"]

STATE_SOURCES = ("odometry", "gps_imu")
WGS84_A = 6378137.0  #: WGS 84 semi-major axis, m
WGS84_E2 = 6.69437999014e-3  #: WGS 84 first eccentricity squared


@dataclass(frozen=True)
class Datum:
    """Origin of the local east / north frame.

    Parameters
    ----------
    lat_deg : float
        Latitude, deg in [-89, 89] (the approximation degenerates at the poles).
    lon_deg : float
        Longitude, deg in [-180, 180].
    """

    lat_deg: float
    lon_deg: float

    def __post_init__(self) -> None:
        for name, lim in (("lat_deg", 89.0), ("lon_deg", 180.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > lim:
                raise C3DInputError(f"datum {name}: must be a number in [-{lim:g}, {lim:g}] deg, got {v!r}")

    def radii(self) -> tuple[float, float]:
        """``(M, N cos(lat0))``: metres per radian of latitude and of longitude at the datum."""
        phi = math.radians(self.lat_deg)
        w = 1.0 - WGS84_E2 * math.sin(phi) ** 2
        m = WGS84_A * (1.0 - WGS84_E2) / w ** 1.5
        n = WGS84_A / math.sqrt(w)
        return m, n * math.cos(phi)


def _wrap_deg(d: float) -> float:
    return (d + 180.0) % 360.0 - 180.0


def local_from_geodetic(*, lat_deg: float, lon_deg: float, datum: Datum) -> tuple[float, float]:
    """East / north metres of ``(lat_deg, lon_deg)`` from ``datum`` (equirectangular, see the module).

    Examples
    --------
    >>> x, y = local_from_geodetic(lat_deg=0.0, lon_deg=0.001, datum=Datum(0.0, 0.0))
    >>> round(x, 3), round(y, 3)
    (111.319, 0.0)
    """
    m, n_cos = datum.radii()
    east = math.radians(_wrap_deg(float(lon_deg) - datum.lon_deg)) * n_cos
    north = math.radians(float(lat_deg) - datum.lat_deg) * m
    return east, north


def geodetic_from_local(*, east: float, north: float, datum: Datum) -> tuple[float, float]:
    """``(lat_deg, lon_deg)`` of east / north metres from ``datum``: the exact inverse of
    :func:`local_from_geodetic`."""
    m, n_cos = datum.radii()
    lat = datum.lat_deg + math.degrees(float(north) / m)
    lon = _wrap_deg(datum.lon_deg + math.degrees(float(east) / n_cos))
    return lat, lon


class GpsImuFusion:
    """Builds ``(stamp, eta, nu)`` states from fix, GPS-velocity and IMU messages (thread-safe).

    Parameters
    ----------
    datum : Datum or None
        Origin of the local frame; ``None``: the first finite fix.
    max_spread_s : float
        Largest accepted spread of the three streams' stamps in one state, s (default 0.5,
        the fail-safe's timeout).

    Examples
    --------
    >>> f = GpsImuFusion(datum=Datum(10.0, 20.0))
    >>> f.on_fix(stamp=1.0, lat_deg=10.0, lon_deg=20.0), f.on_velocity(stamp=1.0, east=0.0, north=1.0)
    (None, None)
    >>> s, eta, nu = f.on_imu(stamp=1.0, q=(0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)), r=0.1)
    >>> s, np.round(eta, 6).tolist(), np.round(nu, 6).tolist()
    (1.0, [0.0, 0.0, 1.570796], [1.0, 0.0, 0.1])
    """

    def __init__(self, *, datum: Datum | None = None, max_spread_s: float = 0.5) -> None:
        if isinstance(max_spread_s, bool) or not isinstance(max_spread_s, (int, float)) \
                or not math.isfinite(max_spread_s) or max_spread_s <= 0:
            raise C3DInputError(f"max_spread_s: must be a number > 0 s, got {max_spread_s!r}")
        self.datum = datum
        self.max_spread_s = float(max_spread_s)
        self._lock = threading.Lock()
        self._last: dict[str, tuple[float, tuple[float, ...]] | None] = {"fix": None, "vel": None, "imu": None}
        self._fresh = {"fix": False, "vel": False, "imu": False}

    def on_fix(self, *, stamp: float, lat_deg: float, lon_deg: float):
        """A NavSatFix (deg); returns a state ``(stamp, eta, nu)`` or ``None``."""
        with self._lock:
            if self.datum is None and math.isfinite(lat_deg) and math.isfinite(lon_deg):
                self.datum = Datum(float(lat_deg), _wrap_deg(float(lon_deg)))
            if self.datum is None:
                east = north = math.nan
            else:
                east, north = local_from_geodetic(lat_deg=lat_deg, lon_deg=lon_deg, datum=self.datum)
            return self._offer("fix", stamp, (east, north))

    def on_velocity(self, *, stamp: float, east: float, north: float):
        """A GPS velocity in ENU (m/s); returns a state or ``None``."""
        with self._lock:
            return self._offer("vel", stamp, (float(east), float(north)))

    def on_imu(self, *, stamp: float, q: tuple[float, float, float, float], r: float):
        """An IMU sample: orientation ``q = (x, y, z, w)`` and yaw rate ``r`` (rad/s); returns a state or ``None``."""
        with self._lock:
            return self._offer("imu", stamp, (yaw_from_quaternion(*(float(c) for c in q)), float(r)))

    def _offer(self, key: str, stamp: float, values: tuple[float, ...]):
        stamp = float(stamp)
        prev = self._last[key]
        self._last[key] = (stamp, values)
        if prev is not None and not stamp > prev[0]:
            self._fresh[key] = False
            return self._state(stamp)  # out of order: the gate rejects it and says so
        self._fresh[key] = True
        if not all(self._fresh.values()):
            return None
        for k in self._fresh:
            self._fresh[k] = False
        stamps = [self._last[k][0] for k in self._last]
        newest, oldest = max(stamps), min(stamps)
        return self._state(oldest if newest - oldest > self.max_spread_s + 1e-9 else newest)

    def _state(self, stamp: float):
        if any(v is None for v in self._last.values()):
            return None
        (x, y), (ve, vn), (psi, r) = self._last["fix"][1], self._last["vel"][1], self._last["imu"][1]
        u, v = body_from_world(ve, vn, psi)
        return stamp, np.array([x, y, psi]), np.array([u, v, r])
