"""Tune the PID baseline's gains on tuning seeds (>= 1000), never on evaluation seeds.

Coordinate search (see :mod:`c3d_asv.control.tuning`) over the PID gains on random goals,
headings and winds with the nominal WAM-V 16; prints the best parameters as JSON. The
defaults of :class:`c3d_asv.control.pid.PIDParams` are the result of

    PYTHONPATH=src .venv/bin/python benchmarks/tune_pid.py --seeds 12 --passes 2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from c3d_asv.control.pid import PIDController, PIDParams
from c3d_asv.control.tuning import FIRST_TUNING_SEED, coordinate_search

GRID = {
    "surge_max": (0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.8),
    "turn_power": (1.0, 2.0, 4.0, 8.0, 16.0),
    "kp_d": (0.1, 0.2, 0.3, 0.5, 0.8),
    "kd_d": (0.0, 0.3, 0.6, 1.0, 2.0, 3.0, 4.0),
    "kp_h": (0.5, 0.8, 1.2, 2.0, 3.0),
    "kd_h": (0.5, 1.0, 1.5, 2.5, 4.0),
    "ki_h": (0.0, 0.02, 0.05, 0.1),
    "ki_d": (0.0, 0.01, 0.03),
    "d_switch": (1.5, 2.0, 3.0, 4.0),
    "hysteresis": (0.5, 1.0, 2.0),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=12, help="number of tuning seeds from 1000")
    ap.add_argument("--passes", type=int, default=2)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    seeds = range(FIRST_TUNING_SEED, FIRST_TUNING_SEED + args.seeds)
    log = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    best, cost = coordinate_search(
        make_controller=lambda p: (lambda sim: PIDController(params=dataclasses.replace(p, control_dt=sim.control_dt))),
        start=PIDParams(), grid=GRID, seeds=seeds, passes=args.passes, log=log)
    print(json.dumps({"objective": cost, "seeds": [seeds.start, seeds.stop - 1],
                      "params": dataclasses.asdict(best)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
