"""Score a controller on far-goal tuning problems (seeds >= 1000, never evaluation seeds).

:func:`c3d_asv.control.tuning.far_tuning_case`: goals 30-90 m away, breezes of 0-4 m/s and
waves of 0-8 cm, each run 400 s; the objective is the tuning objective (mean distance m + mean
heading rad over the paper's window, ``10 + pi`` for a problem never reached). Prints JSON.
The skid limit's reach (``OuterLoopParams.skid_within_m``) was chosen with

    PYTHONPATH=src .venv/bin/python benchmarks/far_goals.py --controller c3d-nominal --seeds 3000:3024
    PYTHONPATH=src .venv/bin/python benchmarks/far_goals.py --controller c3d-nominal --seeds 3000:3024 \\
        --outer skid_within_m=inf

(and seeds 3024:3048); the figures are in the notes of :mod:`c3d_asv.control.outer`.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace

import numpy as np

from c3d_asv.control.factory import CONTROLLER_NAMES, ControllerSettings, make_controller
from c3d_asv.control.tuning import FIRST_TUNING_SEED, evaluate_case, far_tuning_case, objective

DURATION_S = 400.0


def _settings(outer: dict[str, float]) -> ControllerSettings:
    s = ControllerSettings()
    return replace(s, outer=replace(s.outer, **outer)) if outer else s


def _one(job: tuple[str, int, dict[str, float]]) -> dict:
    name, seed, outer = job
    settings = _settings(outer)
    m = evaluate_case(lambda sim: make_controller(name, plant=sim, settings=settings), far_tuning_case(seed),
                      duration_s=DURATION_S)
    return {"seed": seed, "objective": objective(m), "reached_at_s": m.get("reached_at_s"),
            "mean_distance_error_m": m.get("mean_distance_error_m"),
            "mean_heading_error_deg": m.get("mean_heading_error_deg")}


def _outer_value(text: str) -> tuple[str, float]:
    key, sep, value = text.partition("=")
    if not sep:
        raise argparse.ArgumentTypeError(f"--outer: expected KEY=VALUE, got {text!r}")
    try:
        return key, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--outer {key}: not a number: {value!r}") from None


def _seeds(text: str) -> range:
    first, sep, last = text.partition(":")
    try:
        lo, hi = int(first), int(last)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--seeds: expected FIRST:LAST, got {text!r}") from None
    if not sep or lo < FIRST_TUNING_SEED or hi <= lo:
        raise argparse.ArgumentTypeError(f"--seeds: FIRST:LAST with {FIRST_TUNING_SEED} <= FIRST < LAST")
    return range(lo, hi)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--controller", choices=CONTROLLER_NAMES, default="c3d-nominal")
    ap.add_argument("--seeds", type=_seeds, default=range(3000, 3024), help="FIRST:LAST tuning seeds")
    ap.add_argument("--outer", type=_outer_value, action="append", default=[],
                    help="an OuterLoopParams field, KEY=VALUE (repeatable)")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    outer = dict(args.outer)
    try:
        _settings(outer)
    except (TypeError, ValueError) as exc:
        print(f"far_goals: {exc}", file=sys.stderr)
        return 2
    jobs = [(args.controller, seed, outer) for seed in args.seeds]
    with ProcessPoolExecutor(max(1, args.jobs)) as pool:
        cases = list(pool.map(_one, jobs))
    out = {"controller": args.controller, "outer": {k: (str(v) if math.isinf(v) else v) for k, v in outer.items()},
           "seeds": [args.seeds.start, args.seeds.stop - 1], "duration_s": DURATION_S,
           "objective_mean": float(np.mean([c["objective"] for c in cases])),
           "never_reached": sum(c["reached_at_s"] is None for c in cases), "cases": cases}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
