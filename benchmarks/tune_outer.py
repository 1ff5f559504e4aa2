"""Tune the cascade's outer loop on tuning seeds (>= 1000), never on evaluation seeds.

The outer loop is shared by ``c3d-nominal``, ``c3d`` and ``oracle``; it is tuned with the
oracle's inner loop (the true linearised model), so no learned model and no scenario enters
the tuning. Coordinate search (see :mod:`c3d_asv.control.tuning`) on random goals, headings
and winds with the nominal WAM-V 16; prints the best parameters as JSON. The defaults of
:class:`c3d_asv.control.outer.OuterLoopParams` are the result of

    PYTHONPATH=src .venv/bin/python benchmarks/tune_outer.py --seeds 12 --passes 2

``--changed N`` adds N problems on randomly changed vessels (tuning seeds from 1100, see
:func:`c3d_asv.control.tuning.changed_tuning_case`), ``--launch N`` N problems on vessels
changed on shore and retrained by hand after the launch (seeds from 1200,
:func:`c3d_asv.control.tuning.launch_changed_tuning_case`); the near-field options (``near_line``,
the lateral line of sight, the zig-zag) were compared with ``--seeds 8 --changed 12``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from c3d_asv.control.factory import ControllerSettings
from c3d_asv.control.oracle import OracleController
from c3d_asv.control.outer import OuterLoopParams
from c3d_asv.control.tuning import FIRST_TUNING_SEED, coordinate_search

GRID = {
    "d_bar": (1.5, 2.0, 2.5, 3.0, 4.0),
    "hysteresis": (0.25, 0.5, 1.0, 1.5),
    "k_x": (0.1, 0.15, 0.25, 0.4, 0.6),
    "k_psi": (0.3, 0.45, 0.6, 0.8, 1.0),
    "u_max": (0.4, 0.6, 0.8, 1.0),
    "r_max": (0.2, 0.25, 0.35, 0.5),
    "lateral_accel_max": (0.05, 0.075, 0.1, 0.15, 0.25),
    "slowdown_power": (1.0, 2.0, 4.0),
    "near_line": ("goal", "heading"),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=12, help="number of tuning seeds from 1000")
    ap.add_argument("--passes", type=int, default=2)
    ap.add_argument("--changed", type=int, default=0, help="number of changed-vessel tuning seeds from 1100")
    ap.add_argument("--launch", type=int, default=0,
                    help="number of tuning seeds from 1200 on a vessel changed on shore, retrained by hand")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    seeds = range(FIRST_TUNING_SEED, FIRST_TUNING_SEED + args.seeds)
    log = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))

    def make(p: OuterLoopParams):
        p = dataclasses.replace(p, r_min=-p.r_max)
        return lambda sim: OracleController(plant=sim, outer=p, lqr=ControllerSettings().oracle_lqr)

    best, cost = coordinate_search(make_controller=make, start=OuterLoopParams(), grid=GRID, seeds=seeds,
                                   passes=args.passes, log=log,
                                   changed_seeds=range(1100, 1100 + args.changed),
                                   launch_seeds=range(1200, 1200 + args.launch))
    best = dataclasses.replace(best, r_min=-best.r_max)
    print(json.dumps({"objective": cost, "seeds": [seeds.start, seeds.stop - 1],
                      "params": dataclasses.asdict(best)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
