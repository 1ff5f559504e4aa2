"""Conversions between ROS odometry and the project's 3-DOF state (pure, no ROS needed).

Frames: world ENU (x east, y north, heading :math:`\\psi` counter-clockwise from east); body
x forward, y to port, yaw rate :math:`r` counter-clockwise (the frames of
:mod:`c3d_asv.vessel`, and REP 103's). An Odometry message carries the pose
``(x, y, q)`` with the planar heading in the quaternion ``q``, and a twist.

Twist frame. REP 103 / nav_msgs say the twist is in ``child_frame_id`` (the body), but VRX's
ground truth ``/wamv/sensors/position/p3d_wamv`` (Gazebo's p3d plugin) reports the linear
twist in the *world* frame. ``twist_frame="world"`` (the VRX default used here) rotates the
world velocity into the body with the message's own heading,

.. math:: u = \\cos\\psi\\,\\dot x + \\sin\\psi\\,\\dot y, \\qquad
          v = -\\sin\\psi\\,\\dot x + \\cos\\psi\\,\\dot y,

(the inverse of the kinematics of paper eq. (1)); ``twist_frame="body"`` takes the twist as
``(u, v)`` directly. The yaw rate ``r`` is ``angular.z`` in both (planar motion).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from c3d_asv.errors import C3DInputError

__all__ = [
    "TWIST_FRAMES", "yaw_from_quaternion", "quaternion_from_yaw", "body_from_world",
    "world_from_body", "stamp_seconds", "state_from_odometry", "check_twist_frame",
]

TWIST_FRAMES = ("world", "body")


def check_twist_frame(frame: str) -> str:
    """Return ``frame`` if it is ``"world"`` or ``"body"``.

    Raises
    ------
    C3DInputError
        Otherwise.
    """
    if frame not in TWIST_FRAMES:
        raise C3DInputError(f"twist frame must be one of {', '.join(TWIST_FRAMES)}, got {frame!r}")
    return frame


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about world z) of a unit quaternion, rad in (-pi, pi].

    Uses :math:`\\psi = \\operatorname{atan2}(2(wz + xy), w^2 + x^2 - y^2 - z^2)` (the z-y-x
    Euler yaw, independent of the quaternion's norm); the zero quaternion gives NaN.

    Examples
    --------
    >>> round(yaw_from_quaternion(0.0, 0.0, math.sin(0.5), math.cos(0.5)), 12)
    1.0
    """
    if x == 0.0 and y == 0.0 and z == 0.0 and w == 0.0:
        return math.nan  # not a rotation: the fail-safe rejects the state
    return math.atan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z)


def quaternion_from_yaw(psi: float) -> tuple[float, float, float, float]:
    """Unit quaternion ``(x, y, z, w)`` of a pure heading ``psi`` (rad).

    Examples
    --------
    >>> quaternion_from_yaw(0.0)
    (0.0, 0.0, 0.0, 1.0)
    """
    return (0.0, 0.0, math.sin(0.5 * psi), math.cos(0.5 * psi))


def body_from_world(vx: float, vy: float, psi: float) -> tuple[float, float]:
    """Body velocity ``(u, v)`` (m/s; v to port) of a world velocity ``(vx, vy)`` (m/s east, north).

    Examples
    --------
    >>> u, v = body_from_world(0.0, 1.0, math.pi / 2)   # heading north, moving north
    >>> round(u, 12), round(v, 12)
    (1.0, 0.0)
    """
    c, s = math.cos(psi), math.sin(psi)
    return (c * vx + s * vy, -s * vx + c * vy)


def world_from_body(u: float, v: float, psi: float) -> tuple[float, float]:
    """World velocity ``(vx, vy)`` (m/s east, north) of a body velocity ``(u, v)`` (m/s)."""
    c, s = math.cos(psi), math.sin(psi)
    return (c * u - s * v, s * u + c * v)


def stamp_seconds(stamp: Any) -> float:
    """Seconds of a ROS time: ``rospy.Time`` (``secs``/``nsecs``) or a ``rosbags`` one (``sec``/``nanosec``)."""
    if hasattr(stamp, "secs"):
        return float(stamp.secs) + 1e-9 * float(stamp.nsecs)
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def state_from_odometry(msg: Any, *, twist_frame: str = "world") -> tuple[float, np.ndarray, np.ndarray]:
    """``(stamp_s, eta, nu)`` of a nav_msgs/Odometry message (rospy or rosbags object).

    Parameters
    ----------
    msg : nav_msgs/Odometry
        Any object with ``header.stamp``, ``pose.pose.position``, ``pose.pose.orientation``,
        ``twist.twist.linear`` and ``twist.twist.angular``.
    twist_frame : {"world", "body"}
        Frame of the linear twist (see the module docstring).

    Returns
    -------
    stamp_s : float
        Header stamp, s.
    eta : numpy.ndarray
        ``(x, y, psi)``: m, m, rad.
    nu : numpy.ndarray
        ``(u, v, r)``: m/s, m/s, rad/s. Non-finite inputs give non-finite outputs (the
        fail-safe rejects them).
    """
    check_twist_frame(twist_frame)
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    lin = msg.twist.twist.linear
    ang = msg.twist.twist.angular
    psi = yaw_from_quaternion(float(q.x), float(q.y), float(q.z), float(q.w))
    if twist_frame == "world":
        u, v = body_from_world(float(lin.x), float(lin.y), psi)
    else:
        u, v = float(lin.x), float(lin.y)
    eta = np.array([float(p.x), float(p.y), psi])
    nu = np.array([u, v, float(ang.z)])
    return stamp_seconds(msg.header.stamp), eta, nu
