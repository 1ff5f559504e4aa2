"""``c3d fleet FILE --controller NAME [--seed N] [--out DIR]``: several vessels in one run.

Writes ``DIR/fleet.json`` (separations, give-way orders, every vessel's metrics),
``DIR/fleet.png`` and a folder per vessel as ``c3d run`` writes one, and prints the fleet's
main figures as JSON. ``--no-give-way`` turns the separation rule off, to see what it does.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from c3d_asv.cli_types import duration, output_folder, seed

__all__ = ["register"]

_SHOWN = ("min_separation_m", "min_separation_pair", "min_clearance_m", "time_below_safety_s", "give_way",
          "all_reached", "mean_distance_error_m", "worst_distance_error_m")


def _fleet(args: argparse.Namespace) -> int:
    from c3d_asv.experiments.study import build_controller, make_own_controller
    from c3d_asv.fleet.run import run_fleet, write_fleet
    from c3d_asv.fleet.scenario import load_fleet

    fleet = load_fleet(args.file)
    base = fleet.seed if args.seed is None else args.seed
    plants, controllers = fleet.make_plants(seed=base), []
    for i, (scenario, plant) in enumerate(zip(fleet.vessels, plants)):
        if ":" in args.controller:  # a user's own controller, as for c3d run
            ctrl = make_own_controller(args.controller, args.controller.partition(":")[2], scenario=scenario,
                                       plant=plant, seed=base + i, quick=False)
        else:
            ctrl = build_controller(args.controller, scenario=scenario, plant=plant, seed=base + i)
        controllers.append(ctrl)
    result = run_fleet(fleet, controllers=controllers, seed=base, duration_s=args.duration,
                       separation=False if args.no_give_way else None, plants=plants)
    out = write_fleet(result, fleet=fleet, out_dir=args.out)
    shown = {k: result.metrics.get(k) for k in _SHOWN}
    shown["vessels"] = {name: {k: m.get(k) for k in ("mean_distance_error_m", "mean_heading_error_deg",
                                                      "reached_at_s", "detection_times_s", "false_alarms")}
                        for name, m in result.metrics["vessels"].items()}
    shown["out"] = str(out)
    print(json.dumps(shown))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``fleet`` to the ``c3d`` command."""
    p = sub.add_parser("fleet", help="several vessels in one run, kept apart by a give-way rule")
    p.add_argument("file", type=Path, help="fleet file (.toml; see c3d_asv.fleet.scenario)")
    p.add_argument("--controller", required=True,
                   help="every vessel's controller: pid, c3d-nominal, c3d or oracle, or your own as MODULE:FUNCTION "
                        "(as for c3d run)")
    p.add_argument("--seed", type=seed, default=None, help="vessel i seeds its plant with SEED + i (default: the file's)")
    p.add_argument("--out", required=True, type=output_folder, help="output folder")
    p.add_argument("--duration", type=duration, default=None,
                   help="override the file's duration, s (at most 86400, one day)")
    p.add_argument("--no-give-way", action="store_true", help="no vessel gives way (to measure the rule)")
    p.set_defaults(func=_fleet)
