"""State-to-command latency through ROS 1: ``c3d bench ros --json``.

Starts a ``rosmaster`` on a free loopback port, the backseat (``c3d ros backseat``) in
``event`` mode -- the command is computed on each state message -- and a probe node
(:mod:`c3d_asv.ros.probe`), each in its own process. The probe publishes nav_msgs/Odometry at
10 Hz, stamped with the wall clock just before publishing, and records when both thrust
commands (std_msgs/Float32) that answer it have arrived. The latency covers serialisation,
loopback TCP both ways, the backseat's fail-safe checks and the controller's ``command``.

Reported: ``state_to_command_ms_median`` and ``state_to_command_ms_p99`` over all the states
sent after 10 warm-up states (a late answer is timed as it is; a state still unanswered after
0.5 s, ``lost``, enters the percentiles at 500 ms, a lower bound, so a lost state can never
improve them), ``samples`` (states answered), ``rate_hz``, ``mode``, ``controller`` (the C3D
supervisor by default), the supervisor states seen during the measurement and the 1-minute
load average of the machine (the tail is sensitive to other processes competing for the CPU).
The states come from the nominal scenario's simulator closed on the returned commands. Goal:
median <= 2 ms, p99 <= 10 ms.

On the project's 2-core virtual machine the median is about 1 ms; the p99 is not stable:
5-25 ms from run to run, with or without other load (three runs on an idle machine, load
0.2-0.5: 17.2, 21.9, 24.8 ms; 300-state runs 15-41 ms with a spike roughly every second at
random). The slow samples are threads that wait runnable for 10-70 ms before they run
(measured with per-thread run-queue times); with two idle-priority busy loops keeping both
virtual CPUs awake one 300-state run gave 7.9 ms and two full runs 24.8 and 14.4 ms. The
code path itself takes well under a millisecond (``c3d bench control``: 45 us per C3D step;
the states and commands are published in the calling thread, no queue thread hop).
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["run", "BENCH_SCENARIO", "BENCH_CONTROLLER"]

BENCH_SCENARIO = "nominal"
#: The controller measured (a name for the control factory, or "module:callable").
BENCH_CONTROLLER = "c3d"


def run(*, quick: bool = False) -> dict:
    """Measure and return the latency summary (see the module docstring)."""
    from c3d_asv.ros.runtime import require_ros
    from c3d_asv.ros.testing import RosMaster, ros_node_argv

    require_ros()
    count = 100 if quick else 600
    rate = 10.0
    spec = BENCH_CONTROLLER
    with tempfile.TemporaryDirectory(prefix="c3d-bench-ros-") as tmp:
        work = Path(tmp)
        out = work / "probe.json"
        with RosMaster(workdir=work) as master:
            backseat = master.spawn(
                ros_node_argv("backseat", "--controller", spec, "--mode", "event", "--scenario", BENCH_SCENARIO),
                name="backseat")
            master.wait_for(subscribed=["/wamv/sensors/position/p3d_wamv"], by=backseat, timeout_s=60)
            probe = master.spawn([sys.executable, "-m", "c3d_asv.ros.probe", "--count", str(count),
                                  "--rate", str(rate), "--out", str(out), "--scenario", BENCH_SCENARIO],
                                 name="probe")
            code = probe.wait(timeout_s=60 + count * (1.0 / rate + 0.5))  # every state may wait 0.5 s
            if code != 0 or not out.is_file():
                raise RuntimeError(f"probe failed (exit {code}):\n{probe.output()}\nbackseat:\n{backseat.output()}")
        data = json.loads(out.read_text())
    answered = np.asarray(data["latency_ms"], dtype=float)
    lat = np.concatenate([answered, np.full(int(data["lost"]), 1e3 * float(data["answer_timeout_s"]))])
    return {
        "state_to_command_ms_median": round(float(np.median(lat)), 3),
        "state_to_command_ms_p99": round(float(np.percentile(lat, 99)), 3),
        "lost": int(data["lost"]),
        "samples": int(answered.size),
        "rate_hz": rate,
        "mode": "event",
        "controller": spec,
        "supervisor_states": data.get("supervisor_states", []),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }
