"""ROS 1 deployment: the C3D backseat node, a simulator frontseat on VRX's topics, bags.

This is the only sub-package that imports ``rospy``, and it does so lazily: importing
:mod:`c3d_asv.ros` or any of its pure modules (:mod:`~c3d_asv.ros.convert`,
:mod:`~c3d_asv.ros.gate`, :mod:`~c3d_asv.ros.bags`, :mod:`~c3d_asv.ros.config`) needs no ROS
installation. The nodes call :func:`~c3d_asv.ros.runtime.require_ros` when they start, which
raises a one-line :class:`~c3d_asv.ros.runtime.RosUnavailableError` naming the Debian packages
to install when ``rospy`` is missing.

Modules
-------
config
    Frozen settings of the nodes (topic names, rates, fail-safe timeout, frames).
convert
    Odometry <-> :class:`~c3d_asv.vessel.observation.Observation` conversions (pure).
gate
    The state fail-safe: stale, non-finite or out-of-order states -> zero thrust (pure).
backseat
    The controller node: any :class:`~c3d_asv.control.base.Controller` behind ROS topics.
frontseat
    The project's simulator behind VRX's topics.
bags
    Recorded bags -> :class:`~c3d_asv.koopman.data.TransitionSet` (PyPI ``rosbags``, no ROS).
testing
    A ``rosmaster`` on a free loopback port and child processes, for tests and benchmarks.
"""

__all__: list[str] = []
