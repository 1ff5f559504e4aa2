"""Importing ROS 1 lazily, with a one-line hint when it is missing."""

from __future__ import annotations

import importlib
from types import ModuleType

from c3d_asv.errors import C3DInputError

__all__ = ["RosUnavailableError", "ROS_PACKAGES", "HINT", "require_ros", "ros_available", "sync_publisher"]

#: The Debian 12 packages the nodes need (``make test`` installs them as root).
ROS_PACKAGES: tuple[str, ...] = (
    "python3-rospy", "python3-rosmaster", "python3-rosbag", "python3-std-msgs",
    "python3-geometry-msgs", "python3-nav-msgs", "python3-sensor-msgs",
)

HINT = (
    "ROS 1 is not installed: run make test as root, or apt-get install "
    + " ".join(ROS_PACKAGES)
    + " (a venv also needs /usr/lib/python3/dist-packages appended to sys.path: make ros-system)"
)


class RosUnavailableError(C3DInputError):
    """``rospy`` or a message package cannot be imported; the message says what to install."""


_MODULES = ("rospy", "std_msgs.msg", "geometry_msgs.msg", "nav_msgs.msg", "rosgraph_msgs.msg")


def require_ros() -> ModuleType:
    """Import and return ``rospy`` (checking the message packages the nodes use too).

    Raises
    ------
    RosUnavailableError
        One line: which module is missing and how to install ROS 1.
    """
    for name in _MODULES:
        try:
            importlib.import_module(name)
        except ImportError as exc:
            raise RosUnavailableError(f"{HINT} [missing: {exc.name or name}]") from None
    return importlib.import_module("rospy")


def ros_available() -> bool:
    """True when :func:`require_ros` would succeed."""
    try:
        require_ros()
    except RosUnavailableError:
        return False
    return True


def master_uri() -> str:
    """``ROS_MASTER_URI`` from the environment (default ``http://localhost:11311``)."""
    import os

    return os.environ.get("ROS_MASTER_URI", "http://localhost:11311")


def wait_for_master(*, uri: str, timeout_s: float) -> None:
    """Wait until the master at ``uri`` answers ``getPid``.

    Raises
    ------
    C3DInputError
        If it does not answer within ``timeout_s`` (rospy itself would wait forever).
    """
    import http.client
    import time
    import xmlrpc.client

    class _Transport(xmlrpc.client.Transport):
        def make_connection(self, host):
            conn = super().make_connection(host)
            conn.timeout = 1.0
            return conn

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            code, _, _ = xmlrpc.client.ServerProxy(uri, transport=_Transport()).getPid("/c3d_probe")
            if code == 1:
                return
        except (OSError, http.client.HTTPException, xmlrpc.client.Error):
            pass
        if time.monotonic() >= deadline:
            raise C3DInputError(f"no ROS master answers at {uri} (ROS_MASTER_URI) after {timeout_s:g} s")
        time.sleep(0.1)


def init_node(name: str, *, sim_time: bool, timeout_s: float) -> None:
    """Wait for the master, set ``/use_sim_time`` if asked, then ``rospy.init_node(name)``.

    ``/use_sim_time`` is read by rospy when a node starts, so every node of a simulated-time
    run must see it set: each node that takes ``sim_time`` sets it before initialising.
    """
    rospy = require_ros()
    uri = master_uri()
    wait_for_master(uri=uri, timeout_s=timeout_s)
    if sim_time:
        import xmlrpc.client

        xmlrpc.client.ServerProxy(uri).setParam(f"/{name}", "/use_sim_time", True)
    rospy.init_node(name, anonymous=False)


def sync_publisher(topic: str, *, data_class):
    """A ``rospy.Publisher`` that sends in the caller's thread (``queue_size=None``, TCP_NODELAY).

    A queued publisher hands each message to a per-connection thread and then yields the GIL
    (``time.sleep(0)``), so the message leaves only when that thread is next scheduled: on a
    busy machine, one more wake-up on the state-to-command path. A synchronous publisher
    writes the (small, loopback) message to each subscriber's socket in the publishing thread;
    the price is that a subscriber which stops reading while staying connected eventually
    blocks the publisher once its socket buffer is full (megabytes: minutes of state messages).
    rospy warns about ``queue_size=None`` (a SyntaxWarning); it is chosen here, so the warning
    is silenced.

    Parameters
    ----------
    topic : str
        Topic name.
    data_class : type
        The ROS message class.

    Returns
    -------
    rospy.Publisher
    """
    import warnings

    rospy = require_ros()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SyntaxWarning)
        return rospy.Publisher(topic, data_class, queue_size=None, tcp_nodelay=True)
