"""``c3d bench study``: wall time of a reduced study on this machine, in a temporary folder.

- quick: the CI study (8 tests x 4 controllers x 1 seed, runs of 80 s);
- full: 8 tests x 4 controllers x 2 seeds at the scenarios' own 200 s.

It prints the measured wall times and (full mode) an estimate for the default study (10 seeds)
scaled from the measured time per run (same parallelism); the default study's own measurement is
``timing.total_wall_s`` in the ``results.json`` of ``c3d reproduce``. The controllers' shared
set-up (the nominal Koopman model, cached on disk) is done before the clock starts, as a
warm cache, and timed separately.
"""

from __future__ import annotations

import tempfile
import time

__all__ = ["run"]


def run(*, quick: bool) -> dict:
    """Run the reduced study and return its timings (s)."""
    from c3d_asv.experiments.executors import LocalExecutor, available_cores
    from c3d_asv.experiments.study import StudyConfig, _prepare, load_tests, run_study

    seeds = (0,) if quick else (0, 1)
    duration = 80.0 if quick else None
    config = StudyConfig(seeds=seeds, duration_s=duration, quick=quick)
    scenarios = load_tests(config.tests)
    t0 = time.perf_counter()
    _prepare(config, scenarios=scenarios, controllers=config.controllers)
    prepare_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="c3d-bench-study-") as tmp:
        outcome = run_study(config, out_dir=tmp, executor=LocalExecutor(), progress=False, prepare=False)
    n = outcome.computed
    per_run = outcome.wall_s / n if n else None
    full_runs = len(config.tests) * len(config.controllers) * 10
    # only the full-length runs scale to the default study (a quick run is not a shorter full run:
    # retraining costs the same in both)
    estimate = None if (per_run is None or quick) else prepare_s + full_runs * per_run + (
        outcome.total_wall_s - outcome.wall_s)
    return {
        "runs": n,
        "failed": len(outcome.failures),
        "cores": available_cores(),
        "prepare_s": round(prepare_s, 2),
        "runs_wall_s": round(outcome.wall_s, 2),
        "total_wall_s": round(outcome.total_wall_s, 2),
        "run_wall_s_sum": round(sum(r.get("wall_s") or 0.0 for r in outcome.runs), 2),
        "wall_s_per_run": None if per_run is None else round(per_run, 3),
        "estimated_default_study_s": None if estimate is None else round(estimate, 1),
    }
