"""State-to-command latency through ROS 1: ``c3d bench ros --json``.

Starts a ``rosmaster`` on a free loopback port, the backseat (``c3d ros backseat``) in
``event`` mode -- the command is computed on each state message -- and a probe node
(:mod:`c3d_asv.ros.probe`), each in its own process. The probe publishes nav_msgs/Odometry at
10 Hz, stamped with the wall clock just before publishing, and records when both thrust
commands (std_msgs/Float32) that answer it have arrived. The latency covers serialisation,
loopback TCP both ways, the backseat's fail-safe checks and the controller's ``command``.

Reported: ``state_to_command_ms_median`` and ``state_to_command_ms_p99`` over the answered
states (after 10 warm-up states), ``lost`` (states with no answer within 90 % of a period),
``samples``, ``rate_hz``, ``mode`` and ``controller``. Goal: median <= 2 ms, p99 <= 10 ms.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["run", "bench_controller", "BENCH_SCENARIO"]

BENCH_SCENARIO = "nominal"


def bench_controller():
    """The controller measured: the cascade on the true vessel model of the nominal scenario."""
    from c3d_asv.control.oracle import OracleController
    from c3d_asv.experiments.scenario import load_scenario

    return OracleController(plant=load_scenario(BENCH_SCENARIO).make_plant())


def run(*, quick: bool = False) -> dict:
    """Measure and return the latency summary (see the module docstring)."""
    from c3d_asv.experiments.scenario import load_scenario
    from c3d_asv.ros.runtime import require_ros
    from c3d_asv.ros.testing import RosMaster, c3d_argv

    require_ros()
    count = 100 if quick else 600
    rate = 10.0
    goal = load_scenario(BENCH_SCENARIO).goal
    spec = "c3d_asv.bench.ros:bench_controller"
    with tempfile.TemporaryDirectory(prefix="c3d-bench-ros-") as tmp:
        work = Path(tmp)
        out = work / "probe.json"
        with RosMaster(workdir=work) as master:
            backseat = master.spawn(
                c3d_argv("ros", "backseat", "--controller", spec, "--mode", "event",
                         "--goal", str(goal[0]), str(goal[1]), str(math.degrees(goal[2]))),
                name="backseat")
            master.wait_for(subscribed=["/wamv/sensors/position/p3d_wamv"], by=backseat, timeout_s=60)
            probe = master.spawn([sys.executable, "-m", "c3d_asv.ros.probe", "--count", str(count),
                                  "--rate", str(rate), "--out", str(out),
                                  "--goal", str(goal[0]), str(goal[1]), str(goal[2])], name="probe")
            code = probe.wait(timeout_s=60 + count / rate * 2)
            if code != 0 or not out.is_file():
                raise RuntimeError(f"probe failed (exit {code}):\n{probe.output()}\nbackseat:\n{backseat.output()}")
        data = json.loads(out.read_text())
    lat = np.asarray(data["latency_ms"], dtype=float)
    return {
        "state_to_command_ms_median": round(float(np.median(lat)), 3),
        "state_to_command_ms_p99": round(float(np.percentile(lat, 99)), 3),
        "lost": int(data["lost"]),
        "samples": int(lat.size),
        "rate_hz": rate,
        "mode": "event",
        "controller": "oracle cascade (nominal)",
    }
