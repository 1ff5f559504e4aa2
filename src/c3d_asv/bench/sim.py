"""Simulator speed: ``c3d bench sim --json``.

``realtime_factor``: simulated seconds per wall second for one vessel at 100 Hz physics with
every effect on (delay, lag, gusty wind, wave drift, varying current, sensor noise, a timed
change), stepped through the Plant contract at a 10 Hz control rate.
``batched_vessel_steps_per_s``: physics steps per wall second for many vessels stepped
together. Medians over repeats.
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from c3d_asv.vessel import (
    Current,
    Environment,
    MotorEfficiency,
    Simulator,
    WaveDrift,
    Wind,
)
from c3d_asv.vessel.simulator import BatchSimulator

__all__ = ["run"]


def _single(n_steps: int, repeats: int) -> float:
    env = Environment(
        wind=Wind(speed_mps=5.0, direction_deg=120.0, gust_std_mps=2.0, gust_tau_s=2.0),
        waves=WaveDrift(enabled=True, amplitude_m=0.1, direction_deg=100.0),
        current=Current(speed_mps=0.2, direction_deg=30.0, variation_std_mps=0.05),
    )
    sim = Simulator(environment=env, changes=[MotorEfficiency(time_s=5.0, side="starboard", factor=0.8)])
    rng = np.random.default_rng(0)
    cmds = rng.uniform(-1, 1, size=(n_steps, 2))
    sim.reset(seed=0)
    for c in cmds[:50]:  # compile and warm up
        sim.step(c)
    rates = []
    for _ in range(repeats):
        sim.reset(seed=1)
        t0 = time.perf_counter()
        for c in cmds:
            sim.step(c)
        wall = time.perf_counter() - t0
        rates.append(n_steps * sim.control_dt / wall)
    return statistics.median(rates)


def _batched(n_vessels: int, n_steps: int, repeats: int) -> float:
    env = Environment(wind=Wind(speed_mps=5.0, direction_deg=120.0, gust_std_mps=2.0))
    b = BatchSimulator(n=n_vessels, environment=env)
    cmds = np.random.default_rng(0).uniform(-1, 1, size=(n_vessels, 2))
    b.step(cmds)
    rates = []
    for _ in range(repeats):
        b.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(n_steps):
            b.step(cmds)
        wall = time.perf_counter() - t0
        rates.append(n_vessels * n_steps * b.n_sub / wall)
    return statistics.median(rates)


def run(*, quick: bool = False) -> dict:
    """Measure and return ``{"realtime_factor": ..., "batched_vessel_steps_per_s": ...}``."""
    n = 2000 if quick else 20000
    return {
        "realtime_factor": round(_single(n, 3 if quick else 5), 1),
        "batched_vessel_steps_per_s": round(_batched(1000, 10 if quick else 50, 3), 0),
        "physics_hz": 100,
        "control_hz": 10,
    }
