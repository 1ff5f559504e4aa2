"""``c3d bench control``: the cost of one full C3D control step.

One step of :class:`~c3d_asv.control.supervisor.C3DSupervisor` in station keeping: measurement
check, detector update (composite change point detector), outer loop, lifting (deep
Koopman) and LQR with integrator and anti-windup (one compiled call in the loop; the parts
below time the lifting and the LQR step apart). The vessel is the nominal simulator (its own
step is not timed); the nominal model and the calibrated detector come from the cache (built
on first use). ``max_retrains=0`` keeps the supervisor in station keeping, so every timed
step does the same work. Times are wall-clock per step on one core, microseconds.

Also reported: the parts alone (outer loop, lift, LQR step, detector update), measured in
isolation on the same recorded states, and the thread CPU time per step (``cpu_us_*``):
on a shared machine the wall-clock p99 includes preemption by other processes (scheduler
slices of a few milliseconds), which the CPU time does not.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

__all__ = ["run"]


def _stats(ns: np.ndarray) -> tuple[float, float]:
    us = np.asarray(ns, dtype=float) / 1e3
    return float(np.median(us)), float(np.percentile(us, 99))


def run(*, quick: bool) -> dict:
    """Time the control step; returns ``step_us_median``, ``step_us_p99`` and the parts."""
    from c3d_asv.control.factory import ControllerSettings, make_controller
    from c3d_asv.vessel import Simulator

    settings = ControllerSettings()
    settings = replace(settings, supervisor=replace(settings.supervisor, max_retrains=0))
    sim = Simulator()
    ctl = make_controller("c3d", plant=sim, settings=settings)
    goal = (12.0, 9.0, 1.0)
    obs = sim.reset(seed=1, initial_pose=(0.0, 0.0, 0.0))
    ctl.reset(goal=goal)
    warm, n = (100, 400) if quick else (300, 3000)
    times = np.empty(n, dtype=np.int64)
    cpu = np.empty(n, dtype=np.int64)
    recorded = []
    for k in range(warm + n):
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        a = ctl.command(obs)
        t1 = time.perf_counter_ns()
        c1 = time.thread_time_ns()
        if k >= warm:
            times[k - warm] = t1 - t0
            cpu[k - warm] = c1 - c0
            recorded.append((obs, a))
        obs = sim.step(a)
    ctl.close()
    med, p99 = _stats(times)
    cpu_med, cpu_p99 = _stats(cpu)

    # the parts alone, on the recorded measurements
    cascade = ctl.cascade
    outer, inner, model, det = cascade.outer, cascade.inner, cascade.inner.model, ctl.detector
    parts = {}
    m = len(recorded)
    t_outer = np.empty(m, dtype=np.int64)
    t_lift = np.empty(m, dtype=np.int64)
    t_lqr = np.empty(m, dtype=np.int64)
    t_det = np.empty(m - 1, dtype=np.int64)
    for i, (o, a) in enumerate(recorded):
        eta, nu = np.asarray(o.eta, dtype=float), np.asarray(o.nu, dtype=float)
        t0 = time.perf_counter_ns()
        u_ref, r_ref = outer.reference(eta=eta, nu=nu, goal=goal)
        t1 = time.perf_counter_ns()
        z = cascade.lift(nu)
        t2 = time.perf_counter_ns()
        inner.step(nu=nu, nu_ref=np.array([u_ref, r_ref]), z=z)
        t3 = time.perf_counter_ns()
        t_outer[i], t_lift[i], t_lqr[i] = t1 - t0, t2 - t1, t3 - t2
        if i + 1 < m:
            nu_next = np.asarray(recorded[i + 1][0].nu, dtype=float)
            t4 = time.perf_counter_ns()
            det.update(nu, a, nu_next, 0.05)
            t_det[i] = time.perf_counter_ns() - t4
    for name, arr in (("outer", t_outer), ("lift", t_lift), ("lqr", t_lqr), ("detector", t_det)):
        parts[f"{name}_us_median"] = _stats(arr)[0]
    return {"step_us_median": med, "step_us_p99": p99, "cpu_us_median": cpu_med, "cpu_us_p99": cpu_p99,
            "steps": int(n), **parts,
            "lifted_dim": int(model.A.shape[0])}
