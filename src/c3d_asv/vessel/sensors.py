"""Sensor models: noise, sample rates and scenario-driven faults.

The measured pose is ``(x, y, psi)`` plus Gaussian noise (heading wrapped to (-pi, pi]); the
measured velocity is ``(u, v, r)`` plus Gaussian noise. Defaults are the paper's measured
standard deviations: position 0.180 m, heading 0.008 rad, linear velocity 0.013 m/s, yaw rate
0.008 rad/s.

A sensor slower than the control loop holds its last sample; the observation's
``pose_stamp``/``velocity_stamp`` say when it was taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from c3d_asv.errors import ScenarioError
from c3d_asv.vessel._checks import check_number

__all__ = ["SensorConfig", "SensorFault", "FAULT_KINDS", "CHANNELS"]

FAULT_KINDS = ("dropout", "nan", "inf", "freeze", "jump", "heading_wrap", "outlier")
CHANNELS = ("pose", "velocity", "all")


@dataclass(frozen=True)
class SensorConfig:
    """Noise and rates of the pose and velocity sensors.

    Parameters
    ----------
    position_std_m, heading_std_rad, velocity_std_mps, yaw_rate_std_radps : float
        Standard deviations of zero-mean Gaussian noise.
    pose_rate_hz, velocity_rate_hz : float or None
        Sample rates, Hz; ``None`` means one fresh sample every control step.
    """

    position_std_m: float = 0.180
    heading_std_rad: float = 0.008
    velocity_std_mps: float = 0.013
    yaw_rate_std_radps: float = 0.008
    pose_rate_hz: float | None = None
    velocity_rate_hz: float | None = None

    def __post_init__(self) -> None:
        check_number("sensors.position_std_m", self.position_std_m, 0.0, 100.0)
        check_number("sensors.heading_std_rad", self.heading_std_rad, 0.0, math.pi)
        check_number("sensors.velocity_std_mps", self.velocity_std_mps, 0.0, 10.0)
        check_number("sensors.yaw_rate_std_radps", self.yaw_rate_std_radps, 0.0, 10.0)
        for name in ("pose_rate_hz", "velocity_rate_hz"):
            value = getattr(self, name)
            if value is not None:
                check_number(f"sensors.{name}", value, 1e-3, 1e4)


@dataclass(frozen=True)
class SensorFault:
    """A sensor fault active on ``[start_s, start_s + duration_s)``.

    Kinds
    -----
    ``dropout``
        No new samples: the last value is held and its stamp ages (a lost GPS fix).
    ``nan`` / ``inf``
        The sensor reports NaN / +inf values (stamps keep updating).
    ``freeze``
        The sensor repeats its last value with fresh stamps (a stuck driver).
    ``jump``
        Position offset by ``magnitude`` m toward east-north-east (a GPS multipath jump);
        on the velocity channel, ``magnitude`` m/s added to surge.
    ``heading_wrap``
        Heading reported in [0, 2 pi) instead of (-pi, pi] (a driver convention change).
    ``outlier``
        A single sample at ``start_s`` offset by ``magnitude`` (m on pose, m/s on velocity).

    Parameters
    ----------
    kind : str
        One of :data:`FAULT_KINDS`.
    channel : str
        ``"pose"``, ``"velocity"`` or ``"all"``.
    start_s, duration_s : float
        Active interval, s.
    magnitude : float
        Size for ``jump`` and ``outlier``.
    """

    kind: str
    channel: str = "all"
    start_s: float = 0.0
    duration_s: float = 1.0
    magnitude: float = 10.0

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ScenarioError(f"faults.kind: must be one of {', '.join(FAULT_KINDS)}; got {self.kind!r}")
        if self.channel not in CHANNELS:
            raise ScenarioError(f"faults.channel: must be one of {', '.join(CHANNELS)}; got {self.channel!r}")
        check_number("faults.start_s", self.start_s, 0.0, 1e7)
        check_number("faults.duration_s", self.duration_s, 0.0, 1e7)
        check_number("faults.magnitude", self.magnitude, -1e4, 1e4)

    def active(self, t: float, *, step_s: float) -> bool:
        """Whether the fault acts on the sample at time ``t``, s.

        An ``outlier`` acts on the one sample in ``[start_s, start_s + step_s)``.
        """
        if self.kind == "outlier":
            return self.start_s - 1e-9 <= t < self.start_s + step_s - 1e-9
        return self.start_s - 1e-9 <= t < self.start_s + self.duration_s - 1e-9

    def affects(self, channel: str) -> bool:
        return self.channel in ("all", channel)
