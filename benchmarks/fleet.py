"""Fleets on random problems: what the give-way rule buys and what it costs.

Each problem puts ``--vessels`` WAM-V 16s on the edge of a 60 m square with goals in its middle
30 m (so their tracks cross), goals at least two safety radii apart, random goal headings and a
0-4 m/s breeze from anywhere; problem ``k`` is drawn with seed ``2000 + k`` (not an evaluation
or tuning seed of the study). Every problem runs with and without the rule, for each controller.
The rule was designed on problems 0-11 (three vessels, C3D nominal); problems from 12 on are
the ones to measure it with.

    python benchmarks/fleet.py [--first 12] [--problems 24] [--vessels 3] [--controllers c3d-nominal,c3d]
                               [--motor-loss] [--jobs 2]

prints JSON: per controller and rule setting, the median and minimum of the closest approach
(m), how many runs came closer than the safety radius and how many had the vessels' bounding
circles overlap (``min_clearance_m`` < 0: a collision is possible), the vessels that never reached
their goal, the mean distance error over the paper's window (m, mean over vessels and runs), and
C3D's detections and false alarms summed over the runs' vessels.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from concurrent.futures import ProcessPoolExecutor

import numpy as np

RADIUS = 6.0


def problem(k: int, *, n: int, duration_s: float, motor_loss: bool = False) -> dict:
    rng = np.random.default_rng(2000 + k)
    goals: list[tuple[float, float]] = []
    while len(goals) < n:
        g = tuple(rng.uniform(15.0, 45.0, size=2))
        if all(math.dist(g, h) >= 2.0 * RADIUS + 1.0 for h in goals):
            goals.append(g)
    starts: list[tuple[float, float]] = []
    while len(starts) < n:
        side, s = int(rng.integers(4)), float(rng.uniform(0.0, 60.0))
        p = [(s, 0.0), (60.0, s), (s, 60.0), (0.0, s)][side]
        if all(math.dist(p, q) >= 2.0 * RADIUS for q in starts):
            starts.append(p)
    vessels = []
    for i, (p, g) in enumerate(zip(starts, goals)):
        toward = math.degrees(math.atan2(g[1] - p[1], g[0] - p[0]))
        vessels.append({"name": f"v{i}",
                        "initial": {"x_m": p[0], "y_m": p[1], "heading_deg": toward},
                        "goal": {"x_m": g[0], "y_m": g[1], "heading_deg": float(rng.uniform(-180.0, 180.0))}})
    if motor_loss:  # the second vessel's port motor drops to 60 % on its way
        vessels[1]["changes"] = [{"kind": "motor_efficiency", "time_s": 15.0, "side": "port", "factor": 0.6}]
    return {"name": f"random{k}", "duration_s": duration_s, "fleet": {"safety_radius_m": RADIUS},
            "environment": {"wind": {"speed_mps": float(rng.uniform(0.0, 4.0)),
                                     "direction_deg": float(rng.uniform(-180.0, 180.0)),
                                     "gust_std_mps": 0.3, "gust_tau_s": 3.0}},
            "vessels": vessels}


def one(job: tuple[int, int, float, str, bool, bool]) -> dict:
    from c3d_asv.experiments.study import build_controller
    from c3d_asv.fleet import fleet_from_dict, run_fleet

    k, n, duration, controller, give_way, motor_loss = job
    fleet = fleet_from_dict(problem(k, n=n, duration_s=duration, motor_loss=motor_loss), source=f"random{k}")
    plants = fleet.make_plants(seed=0)
    ctrls = [build_controller(controller, scenario=s, plant=p, seed=i) for i, (s, p) in
             enumerate(zip(fleet.vessels, plants))]
    m = run_fleet(fleet, controllers=ctrls, seed=0, separation=give_way, plants=plants).metrics
    errors = [v["mean_distance_error_m"] for v in m["vessels"].values() if v["mean_distance_error_m"] is not None]
    return {"problem": k, "controller": controller, "give_way": give_way,
            "min_separation_m": m["min_separation_m"], "min_clearance_m": m["min_clearance_m"],
            "unreached": sum(v["reached_at_s"] is None for v in m["vessels"].values()),
            "detections": sum(len(v.get("detection_times_s") or []) for v in m["vessels"].values()),
            "false_alarms": sum(int(v.get("false_alarms") or 0) for v in m["vessels"].values()),
            "errors": errors}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--first", type=int, default=12, help="first problem (0-11: those the rule was designed on)")
    ap.add_argument("--problems", type=int, default=24)
    ap.add_argument("--vessels", type=int, default=3)
    ap.add_argument("--duration", type=float, default=200.0)
    ap.add_argument("--controllers", default="c3d-nominal,c3d")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--motor-loss", action="store_true",
                    help="the second vessel's port motor drops to 60 %% at 15 s (C3D relearns in the fleet)")
    args = ap.parse_args()
    jobs = [(k, args.vessels, args.duration, c, g, args.motor_loss) for c in args.controllers.split(",")
            for g in (False, True) for k in range(args.first, args.first + args.problems)]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        rows = list(pool.map(one, jobs))
    out = {"problems": [args.first, args.first + args.problems - 1], "vessels": args.vessels,
           "motor_loss": args.motor_loss, "safety_radius_m": RADIUS, "results": {}}
    for c in args.controllers.split(","):
        for g in (False, True):
            sel = [r for r in rows if r["controller"] == c and r["give_way"] == g]
            seps = [r["min_separation_m"] for r in sel]
            errs = [e for r in sel for e in r["errors"]]
            out["results"][f"{c}{'' if g else ' (no give-way)'}"] = {
                "closest_median_m": statistics.median(seps),
                "closest_min_m": min(seps),
                "runs_below_safety_radius": sum(s < RADIUS for s in seps),
                "runs_bounding_circles_overlap": sum(r["min_clearance_m"] < 0.0 for r in sel),
                "vessels_never_reached": sum(r["unreached"] for r in sel),
                "mean_distance_error_m": statistics.fmean(errs) if errs else None,
                "detections": sum(r["detections"] for r in sel),
                "false_alarms": sum(r["false_alarms"] for r in sel),
            }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
