"""Tune the Koopman LQR's weights on tuning seeds (>= 1000), never on evaluation seeds.

The weights are tuned for ``c3d-nominal``: the cascade with the nominal deep Koopman model
(trained on random-walk data of the nominal vessel, see
:func:`c3d_asv.control.supervisor.nominal_model`) and the default outer loop, on random goals,
headings and winds with the nominal WAM-V 16 (:mod:`c3d_asv.control.tuning`). The nominal
model is the default one (monotone input map, input-delay shift register); the weights act on
its virtual inputs.
The defaults ``q_i`` and ``r`` of :class:`c3d_asv.control.lqr.KoopmanLQRParams` are the result of

    PYTHONPATH=src .venv/bin/python benchmarks/tune_lqr.py --seeds 12 --passes 2

(searched with the paper's cost, no command-rate weight); the command-rate weight ``r_rate``
and the yaw-rate weight of ``q`` were chosen afterwards on other tuning seeds (the class's
notes give the measurements). The search starts from the current defaults, so it now keeps
that weight while it varies the others.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from c3d_asv.control.cascade import CascadeController
from c3d_asv.control.lqr import KoopmanLQRParams
from c3d_asv.control.supervisor import NominalTraining, nominal_model
from c3d_asv.control.tuning import FIRST_TUNING_SEED, coordinate_search
from c3d_asv.errors import RiccatiError
from c3d_asv.experiments.tune import ZeroThrust
from c3d_asv.vessel import wamv16

GRID = {
    "r": ((0.3, 0.3), (0.5, 0.5), (1.0, 1.0), (3.0, 3.0), (10.0, 10.0), (30.0, 30.0)),
    "q_i": ((0.5, 2.0), (0.5, 8.0), (1.0, 8.0), (2.0, 8.0), (1.0, 16.0), (2.0, 32.0)),
    "q": ((2.0, 0.0, 20.0), (0.0, 0.0, 0.0), (2.0, 0.0, 100.0), (2.0, 0.0, 400.0), (10.0, 0.0, 100.0),
          (0.5, 0.0, 100.0), (2.0, 5.0, 100.0)),
}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=12, help="number of tuning seeds from 1000")
    ap.add_argument("--passes", type=int, default=2)
    ap.add_argument("--cache-dir", default=None)
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    seeds = range(FIRST_TUNING_SEED, FIRST_TUNING_SEED + args.seeds)
    log = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    model, _ = nominal_model(vessel=wamv16(), training=NominalTraining(), cache_dir=args.cache_dir)
    fast = model.to_fast()

    def make(p: KoopmanLQRParams):
        def build(sim):
            try:
                return CascadeController(model=fast, lqr=p)
            except RiccatiError:
                return ZeroThrust()
        return build

    best, cost = coordinate_search(make_controller=make, start=KoopmanLQRParams(), grid=GRID, seeds=seeds,
                                   passes=args.passes, log=log)
    print(json.dumps({"objective": cost, "seeds": [seeds.start, seeds.stop - 1],
                      "params": dataclasses.asdict(best)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
