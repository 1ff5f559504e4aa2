"""Sensor faults in closed loop: ``c3d bench faults --json``.

Every fault of :func:`c3d_asv.experiments.faults.default_cases` (dropouts, NaN, inf, freezes,
GPS jump, heading wrap, single outliers) is added to the built-in ``nominal`` scenario at half
its duration, while the vessel keeps station, and run with the C3D nominal cascade and the
C3D supervisor (the project's default settings: the cached nominal model and calibrated
detector) on the simulator. The table compares each run with the same run (same seed)
without the fault; see :mod:`c3d_asv.experiments.faults` for every column.

``--quick``: one seed; otherwise seeds 0, 1, 2 (distances are means over the seeds).
"""

from __future__ import annotations

import time

from c3d_asv.experiments.faults import default_cases, markdown_table, run_campaign, summarise
from c3d_asv.experiments.scenario import load_scenario

__all__ = ["run"]

CONTROLLERS = ("c3d-nominal", "c3d")
RECOVERY_S = 30.0


def run(*, quick: bool) -> dict:
    """The fault table (``table``), per-seed rows (``rows``) and the settings."""
    t0 = time.perf_counter()
    scenario = load_scenario("nominal")
    start = scenario.duration_s / 2
    cases = default_cases(start_s=start)
    seeds = (0,) if quick else (0, 1, 2)
    out = run_campaign(scenario=scenario, controllers=CONTROLLERS, cases=cases, seeds=seeds, recovery_s=RECOVERY_S)
    table = summarise(out["rows"])
    return {
        "scenario": scenario.name,
        "fault_start_s": start,
        "recovery_s": RECOVERY_S,
        "seeds": list(seeds),
        "controllers": list(CONTROLLERS),
        "cases": out["cases"],
        "table": table,
        "markdown": markdown_table(table, cases=out["cases"]),
        "rows": out["rows"],
        "wall_s": round(time.perf_counter() - t0, 1),
    }
