"""A real ``rosmaster`` and child node processes, for tests and benchmarks.

:class:`RosMaster` starts ``rosmaster --core -p PORT`` on a free loopback port in its own
process session, with ``ROS_HOME`` and ``ROS_LOG_DIR`` inside a given folder (nothing goes to
``~/.ros``), waits until it answers ``getPid`` over XML-RPC, and stops it (and every child
started through :meth:`RosMaster.spawn`) on exit: SIGINT to each process group, SIGKILL after
a grace period. Every wait has a timeout, because a node pointed at a missing master hangs
forever in ``rospy.init_node``.

Example (needs ROS 1)::

    from c3d_asv.ros.testing import RosMaster, ros_node_argv

    with RosMaster(workdir=tmp_path) as master:
        master.set_param("/use_sim_time", True)
        fs = master.spawn(ros_node_argv("frontseat", "nominal", "--sim-time", "--speed", "5"),
                          name="frontseat")
        fs.wait(timeout_s=120)
"""

from __future__ import annotations

import http.client
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import xmlrpc.client
from collections.abc import Sequence
from pathlib import Path

from c3d_asv.ros.runtime import RosUnavailableError, HINT

__all__ = ["RosMaster", "NodeProcess", "free_port", "node_env", "c3d_argv", "ros_node_argv"]


def free_port() -> int:
    """A TCP port that was free on 127.0.0.1 a moment ago (bind port 0, read it, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def node_env(*, master_uri: str, workdir: Path) -> dict[str, str]:
    """Environment for a node talking to ``master_uri`` over loopback, logs inside ``workdir``."""
    env = dict(os.environ)
    env.pop("ROS_HOSTNAME", None)
    env["ROS_MASTER_URI"] = master_uri
    env["ROS_IP"] = "127.0.0.1"
    env["ROS_HOME"] = str(workdir / "ros_home")
    env["ROS_LOG_DIR"] = str(workdir / "ros_log")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def c3d_argv(*args: str) -> list[str]:
    """Command line running ``c3d ARGS`` with this interpreter (no reliance on ``PATH``)."""
    return [sys.executable, "-c", "import sys; from c3d_asv.cli import main; sys.exit(main())", *args]


def ros_node_argv(*args: str) -> list[str]:
    """Command line running ``c3d ros ARGS`` through ``python -m c3d_asv.ros`` (faster start-up)."""
    return [sys.executable, "-m", "c3d_asv.ros", *args]


class _TimeoutTransport(xmlrpc.client.Transport):
    def __init__(self, timeout_s: float) -> None:
        super().__init__()
        self._timeout_s = timeout_s

    def make_connection(self, host):  # noqa: D401 - xmlrpc hook
        conn = super().make_connection(host)
        conn.timeout = self._timeout_s
        return conn


class NodeProcess:
    """A child process in its own session, with its output in ``log``.

    Parameters
    ----------
    argv : sequence of str
        Command line.
    env : dict
        Environment.
    log : pathlib.Path
        File receiving stdout and stderr.
    name : str
        Label used in messages.
    """

    def __init__(self, *, argv: Sequence[str], env: dict[str, str], log: Path, name: str,
                 cwd: Path | None = None) -> None:
        self.name = name
        self.log = Path(log)
        self._fh = open(self.log, "wb")
        self.proc = subprocess.Popen(list(argv), env=env, stdout=self._fh, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True, cwd=cwd)

    @property
    def pid(self) -> int:
        """Process id (also the process group id)."""
        return self.proc.pid

    def alive(self) -> bool:
        """True while the process runs."""
        return self.proc.poll() is None

    def wait(self, *, timeout_s: float) -> int:
        """Wait for the process to end; returns its exit code.

        Raises
        ------
        TimeoutError
            If it still runs after ``timeout_s`` seconds (it is left running).
        """
        try:
            return int(self.proc.wait(timeout=timeout_s))
        except subprocess.TimeoutExpired:
            raise TimeoutError(f"{self.name} still running after {timeout_s:.1f} s; log:\n{self.output()}") from None

    def output(self, *, tail: int = 4000) -> str:
        """The last ``tail`` characters of the process's log."""
        if not self._fh.closed:
            self._fh.flush()
        try:
            return self.log.read_text(errors="replace")[-tail:]
        except OSError:
            return ""

    def signal_group(self, sig: int) -> None:
        """Send ``sig`` to the process's group (ignored if it has already gone)."""
        try:
            os.killpg(self.proc.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def group_alive(self) -> bool:
        """True while any process of the group runs (the leader or a child it started)."""
        try:
            os.killpg(self.proc.pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:
            return True
        return True

    def stop(self, *, grace_s: float = 5.0) -> int | None:
        """SIGINT to the group; SIGKILL to what is left after ``grace_s``; returns the exit code.

        The whole group gets the grace period: a wrapper such as ``rosbag`` exits at once on
        SIGINT while the recorder it started is still closing the bag.
        """
        deadline = time.monotonic() + grace_s
        if self.alive() or self.group_alive():
            self.signal_group(signal.SIGINT)
        while time.monotonic() < deadline:
            self.proc.poll()
            if not self.alive() and not self.group_alive():
                break
            time.sleep(0.02)
        if self.alive() or self.group_alive():
            self.signal_group(signal.SIGKILL)
        try:
            self.proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            pass
        self._fh.close()
        return self.proc.poll()


class RosMaster:
    """A ``rosmaster --core`` on a free loopback port, and the nodes started against it.

    Parameters
    ----------
    workdir : pathlib.Path
        Folder for ``ROS_HOME``, ``ROS_LOG_DIR`` and the processes' logs.
    startup_timeout_s : float
        How long to wait for the master to answer, s.
    attempts : int
        Ports tried (another process may take the free port before the master binds it).
    """

    def __init__(self, *, workdir: Path, startup_timeout_s: float = 10.0, attempts: int = 3) -> None:
        self.workdir = Path(workdir)
        self.startup_timeout_s = float(startup_timeout_s)
        self.attempts = int(attempts)
        self.port: int | None = None
        self.uri: str | None = None
        self._master: NodeProcess | None = None
        self._children: list[NodeProcess] = []

    # ------------------------------------------------------------------ life cycle
    def start(self) -> "RosMaster":
        """Start the master and wait until it answers.

        Raises
        ------
        RosUnavailableError
            If ``rosmaster`` is not installed.
        TimeoutError
            If no attempt answered in time.
        """
        exe = shutil.which("rosmaster")
        if exe is None:
            raise RosUnavailableError(f"{HINT} [missing: rosmaster executable]")
        self.workdir.mkdir(parents=True, exist_ok=True)
        last = ""
        for attempt in range(self.attempts):
            port = free_port()
            uri = f"http://127.0.0.1:{port}"
            env = node_env(master_uri=uri, workdir=self.workdir)
            proc = NodeProcess(argv=[exe, "--core", "-p", str(port), "-w", "3"], env=env,
                               log=self.workdir / f"rosmaster-{attempt}.log", name="rosmaster")
            deadline = time.monotonic() + self.startup_timeout_s
            while time.monotonic() < deadline and proc.alive():
                if self._answers(uri):
                    self.port, self.uri, self._master = port, uri, proc
                    return self
                time.sleep(0.05)
            last = proc.output()
            proc.stop(grace_s=1.0)
        raise TimeoutError(f"rosmaster did not answer within {self.startup_timeout_s} s; log:\n{last}")

    def stop(self) -> None:
        """Stop every child (newest first), then the master."""
        for child in reversed(self._children):
            child.stop()
        self._children.clear()
        if self._master is not None:
            self._master.stop()
            self._master = None

    def __enter__(self) -> "RosMaster":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # ------------------------------------------------------------------ children
    @property
    def env(self) -> dict[str, str]:
        """Environment for nodes using this master."""
        if self.uri is None:
            raise RuntimeError("master not started")
        return node_env(master_uri=self.uri, workdir=self.workdir)

    def spawn(self, argv: Sequence[str], *, name: str, cwd: Path | None = None,
              extra_env: dict[str, str] | None = None) -> NodeProcess:
        """Start a child process against this master; it is stopped by :meth:`stop`."""
        env = self.env
        if extra_env:
            env.update(extra_env)
        child = NodeProcess(argv=argv, env=env, log=self.workdir / f"{name}.log", name=name, cwd=cwd)
        self._children.append(child)
        return child

    def pids(self) -> list[int]:
        """Process ids of the master and of every child started so far."""
        return ([self._master.pid] if self._master is not None else []) + [c.pid for c in self._children]

    # ------------------------------------------------------------------ master API
    def _proxy(self, uri: str | None = None, *, timeout_s: float = 2.0) -> xmlrpc.client.ServerProxy:
        return xmlrpc.client.ServerProxy(uri or self.uri, transport=_TimeoutTransport(timeout_s))

    def _answers(self, uri: str) -> bool:
        try:
            code, _, _ = self._proxy(uri, timeout_s=0.5).getPid("/probe")
            return code == 1
        except (OSError, http.client.HTTPException, xmlrpc.client.Error):
            return False

    def set_param(self, key: str, value) -> None:
        """Set a parameter on the master (e.g. ``/use_sim_time`` before nodes start)."""
        code, msg, _ = self._proxy().setParam("/c3d_test", key, value)
        if code != 1:
            raise RuntimeError(f"setParam {key}: {msg}")

    def system_state(self) -> tuple[dict[str, list[str]], dict[str, list[str]]]:
        """``(publishers, subscribers)``: topic -> node names, from the master."""
        code, msg, state = self._proxy().getSystemState("/c3d_test")
        if code != 1:
            raise RuntimeError(f"getSystemState: {msg}")
        pubs = {t: list(n) for t, n in state[0]}
        subs = {t: list(n) for t, n in state[1]}
        return pubs, subs

    def connections(self, node: str) -> list[tuple[str, str]]:
        """``(topic, direction)`` of a node's live connections (direction ``"o"`` out, ``"i"`` in).

        Asks the node itself (``getBusInfo`` on its XML-RPC API); empty if it is unknown.
        """
        code, _, uri = self._proxy().lookupNode("/c3d_test", node)
        if code != 1:
            return []
        try:
            code, _, info = self._proxy(uri).getBusInfo("/c3d_test")
        except (OSError, http.client.HTTPException, xmlrpc.client.Error):
            return []
        if code != 1:
            return []
        return [(str(row[4]), str(row[2])) for row in info if len(row) < 6 or row[5]]

    def wait_for_connections(self, *, node: str, topics: Sequence[str], direction: str = "o", count: int = 1,
                             timeout_s: float = 20.0, by: NodeProcess | None = None) -> None:
        """Wait until ``node`` has ``count`` live connections in ``direction`` on each topic.

        Raises
        ------
        TimeoutError
            Naming the topics still short of connections.
        """
        deadline = time.monotonic() + timeout_s
        short: list[str] = list(topics)
        while time.monotonic() < deadline:
            conns = self.connections(node)
            short = [t for t in topics if sum(1 for c in conns if c == (t, direction)) < count]
            if not short:
                return
            if by is not None and not by.alive():
                break
            time.sleep(0.05)
        detail = f"; {by.name} log:\n{by.output()}" if by is not None else ""
        raise TimeoutError(f"{node}: fewer than {count} connections on {', '.join(short)}{detail}")

    def wait_for(self, *, subscribed: Sequence[str] = (), published: Sequence[str] = (),
                 timeout_s: float = 20.0, by: NodeProcess | None = None) -> None:
        """Wait until each topic in ``subscribed`` has a subscriber and each in ``published`` a publisher.

        Raises
        ------
        TimeoutError
            Naming the topics still missing (and the log of ``by`` if given).
        """
        deadline = time.monotonic() + timeout_s
        missing: list[str] = []
        while time.monotonic() < deadline:
            pubs, subs = self.system_state()
            missing = [f"subscriber of {t}" for t in subscribed if not subs.get(t)]
            missing += [f"publisher of {t}" for t in published if not pubs.get(t)]
            if not missing:
                return
            if by is not None and not by.alive():
                break
            time.sleep(0.05)
        detail = f"; {by.name} log:\n{by.output()}" if by is not None else ""
        raise TimeoutError(f"still missing after {timeout_s:.0f} s: {', '.join(missing)}{detail}")
