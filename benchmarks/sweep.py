"""Random vessels, damage and goals that no scenario file names: does anything break, and who holds?

Each file ``k`` is drawn with seed ``3000 + k`` (not an evaluation, tuning or fleet seed):

- a vessel scaled from the WAM-V 16 (mass 30-1200 kg, log-uniform; lengths, engine positions
  and wind areas with the cube root of the mass ratio, damping and thrust with the mass, so the
  boat stays controllable), a transport delay of 0.2-0.5 s and a thrust lag of 0.15-0.35 s;
- a goal 0-150 m away (one file in five starts on it) in any direction, any goal heading; the
  run lasts ``--duration`` (200 s) or, for a far goal, the time to get there at 0.4 m/s plus 2 min;
- a wind of 0-6 m/s with gusts, waves (one file in three), a current up to 0.2 m/s (one in three);
- none, one, two or three changes (motor efficiency, thruster angle, added load, engine trim,
  hull drag) at random times, before arrival or while holding station;
- a sensor fault in one file in four; a control rate of 5 or 20 Hz in one in five.

Every file runs with the four controllers on seeds ``0 .. --seeds - 1`` through
``c3d reproduce``; the files are kept in ``--out``.

    python benchmarks/sweep.py [--files 30] [--first 0] [--seeds 1] [--jobs 2] [--out sweep/]

prints JSON: runs, failed runs, values that are not finite, invalid commands; per controller
the runs that reached 2 m of the goal and the mean and median distance error over the last
60 s (m); for ``c3d`` the false alarms (in the files without a change too), and how many large
first changes it saw and how soon (median s).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np

CONTROLLERS = ("pid", "c3d-nominal", "c3d", "oracle")
SIDES = ("port", "starboard")
FAULTS = ("dropout", "nan", "inf", "freeze", "jump", "heading_wrap", "outlier")


def _vessel(rng) -> tuple[dict, dict, float]:
    """``[vessel.overrides]``, ``[vessel.thrust]`` and the mass, kg."""
    mass = float(np.exp(rng.uniform(math.log(30.0), math.log(1200.0))))
    k = mass / 258.0                # the WAM-V 16's mass ratio
    s = k ** (1.0 / 3.0)            # its length ratio
    overrides = {
        "mass": mass, "izz": 704.1 * k * s * s, "xg": -0.286 * s,
        "x_u": 51.3 * k, "x_uu": 72.4 * k / s, "y_v": 40.0 * k, "n_r": 400.0 * k * s * s,
        "engine_x": -2.373776 * s, "engine_y": 1.027135 * s, "hull_y": 1.027135 * s,
        "propeller_offset": 0.278156 * s, "waterline_length": 4.9 * s,
        "wind_cx": 0.5 * s * s, "wind_cy": 0.5 * s * s, "wind_cn": 0.33 * s * s * s,
        "input_delay_s": float(rng.uniform(0.2, 0.5)), "thrust_lag_s": float(rng.uniform(0.15, 0.35)),
    }
    forward = 250.0 * k * float(rng.uniform(0.8, 1.3))
    thrust = {"forward_n": forward, "reverse_n": forward * float(rng.uniform(0.4, 0.8))}
    return overrides, thrust, mass


def _change(rng, *, kind: str, time_s: float, mass: float, length: float) -> dict:
    side = SIDES[int(rng.integers(2))]
    if kind == "motor_efficiency":
        return {"kind": kind, "time_s": time_s, "side": side, "factor": float(rng.uniform(0.0, 0.9))}
    if kind == "thruster_angle":
        return {"kind": kind, "time_s": time_s, "side": side,
                "angle_deg": float(rng.choice([-1.0, 1.0]) * rng.uniform(5.0, 30.0))}
    if kind == "added_load":
        return {"kind": kind, "time_s": time_s, "mass_kg": mass * float(rng.uniform(0.1, 1.0)),
                "x_m": length * float(rng.uniform(-0.3, 0.3)), "y_m": length * float(rng.uniform(-0.15, 0.15))}
    if kind == "engine_trim":
        return {"kind": kind, "time_s": time_s, "side": side, "trim_deg": float(rng.uniform(10.0, 60.0))}
    axis = ("surge_factor", "sway_factor", "yaw_factor")[int(rng.integers(3))]
    return {"kind": "hull_drag", "time_s": time_s, axis: float(rng.uniform(1.5, 4.0))}


def scenario(k: int, *, duration_s: float) -> str:
    """The TOML text of file ``k`` (``duration_s`` at least; longer for a far goal)."""
    rng = np.random.default_rng(3000 + k)
    overrides, thrust, mass = _vessel(rng)
    length = overrides["waterline_length"]
    dist = 0.0 if rng.random() < 0.2 else float(rng.uniform(8.0, 150.0))
    bearing = float(rng.uniform(-math.pi, math.pi))
    duration_s = max(duration_s, round(dist / 0.4 + 120.0))  # time to get there at 0.4 m/s and hold 2 min
    lines = [f'name = "sweep{k:03d}"', f'description = "random sweep file {k}: {mass:.0f} kg, goal {dist:.0f} m"',
             f"duration_s = {duration_s}"]
    if rng.random() < 0.2:
        lines += ["[simulation]", f"control_dt_s = {float(rng.choice([0.05, 0.2]))}"]
    lines += ["[vessel.overrides]", *(f"{key} = {value:.6g}" for key, value in overrides.items()),
              "[vessel.thrust]", *(f"{key} = {value:.6g}" for key, value in thrust.items()),
              "[initial]", "x_m = 0.0", "y_m = 0.0", f"heading_deg = {rng.uniform(-180, 180):.1f}",
              "[goal]", f"x_m = {dist * math.cos(bearing):.2f}", f"y_m = {dist * math.sin(bearing):.2f}",
              f"heading_deg = {rng.uniform(-180, 180):.1f}"]
    wind = float(rng.uniform(0.0, 6.0))
    lines += ["[environment.wind]", f"speed_mps = {wind:.2f}", f"direction_deg = {rng.uniform(-180, 180):.1f}",
              f"gust_std_mps = {wind * rng.uniform(0.0, 0.15):.3f}", "gust_tau_s = 3.0"]
    if rng.random() < 1.0 / 3.0:
        lines += ["[environment.waves]", "enabled = true", f"amplitude_m = {rng.uniform(0.01, 0.1):.3f}",
                  f"direction_deg = {rng.uniform(-180, 180):.1f}", "drift_coefficient = 0.2"]
    if rng.random() < 1.0 / 3.0:
        lines += ["[environment.current]", f"speed_mps = {rng.uniform(0.02, 0.2):.3f}",
                  f"direction_deg = {rng.uniform(-180, 180):.1f}", "variation_std_mps = 0.01"]
    kinds = ("motor_efficiency", "thruster_angle", "added_load", "engine_trim", "hull_drag")
    n_changes = int(rng.choice([0, 1, 1, 2, 3]))
    for _ in range(n_changes):
        t = float(rng.uniform(2.0, 0.75 * duration_s))
        c = _change(rng, kind=kinds[int(rng.integers(len(kinds)))], time_s=round(t, 1), mass=mass, length=length)
        lines += ["[[changes]]", *(f'{key} = "{v}"' if isinstance(v, str) else f"{key} = {v:.6g}"
                                   for key, v in c.items())]
    if rng.random() < 0.25:
        lines += ["[[faults]]", f'kind = "{FAULTS[int(rng.integers(len(FAULTS)))]}"', 'channel = "all"',
                  f"start_s = {rng.uniform(5.0, 0.8 * duration_s):.1f}", f"duration_s = {rng.uniform(0.5, 5.0):.1f}",
                  "magnitude = 3.0"]
    return "\n".join(lines) + "\n"


def _large(change: dict, *, mass: float) -> bool:
    """A change big enough that a user would want it seen (``mass``: the vessel's, kg)."""
    kind = change["kind"]
    if kind == "motor_efficiency":
        return change["factor"] <= 0.6
    if kind == "thruster_angle":
        return abs(change["angle_deg"]) >= 15.0
    if kind == "engine_trim":
        return change["trim_deg"] >= 30.0
    if kind == "added_load":
        return change["mass_kg"] >= 0.5 * mass
    return max(change.get(a, 1.0) for a in ("surge_factor", "sway_factor", "yaw_factor")) >= 2.5


def summarise(results: dict, scenarios: dict[str, dict]) -> dict:
    """The benchmark's JSON from ``results.json`` of the study and the files' tables."""
    runs = results["runs"]

    def finite(x) -> bool:
        if isinstance(x, float):
            return math.isfinite(x)
        if isinstance(x, dict):
            return all(finite(v) for v in x.values())
        if isinstance(x, list):
            return all(finite(v) for v in x)
        return True

    out = {"files": len(scenarios), "runs": len(runs), "failed": len(results.get("failures", [])),
           "not_finite": sum(not finite(r) for r in runs),
           "invalid_commands": sum(int(r.get("invalid_commands") or 0) for r in runs), "controllers": {}}
    for name in CONTROLLERS:
        mine = [r for r in runs if r["controller"] == name]
        final = [r["final_mean_distance_error_m"] for r in mine if r.get("final_mean_distance_error_m") is not None]
        out["controllers"][name] = {
            "runs": len(mine), "reached": sum(r.get("reached_at_s") is not None for r in mine),
            "last_60s_mean_m": statistics.fmean(final) if final else None,
            "last_60s_median_m": statistics.median(final) if final else None,
        }
    c3d = [r for r in runs if r["controller"] == "c3d"]
    unchanged = [r for r in c3d if not scenarios[r["test"]].get("changes")]
    seen, delays = 0, []
    large = 0
    for r in c3d:
        table = scenarios[r["test"]]
        changes = sorted(table.get("changes", []), key=lambda c: c["time_s"])
        if not changes or not _large(changes[0], mass=table["vessel"]["overrides"]["mass"]):
            continue
        large += 1
        t0 = changes[0]["time_s"]
        after = [t for t in r.get("detection_times_s", []) if t >= t0]
        if after:
            seen += 1
            delays.append(after[0] - t0)
    out["c3d"] = {"false_alarms": sum(r["false_alarms"] for r in c3d),
                  "false_alarms_unchanged_runs": sum(r["false_alarms"] for r in unchanged),
                  "unchanged_runs": len(unchanged), "large_first_changes": large, "seen": seen,
                  "median_delay_s": statistics.median(delays) if delays else None}
    return out


def main() -> None:
    import tomllib

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--files", type=int, default=30)
    p.add_argument("--first", type=int, default=0)
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--duration", type=float, default=200.0)
    p.add_argument("--out", default="sweep")
    args = p.parse_args()
    out = Path(args.out)
    (out / "files").mkdir(parents=True, exist_ok=True)
    paths, tables = [], {}
    for k in range(args.first, args.first + args.files):
        text = scenario(k, duration_s=args.duration)
        path = out / "files" / f"sweep{k:03d}.toml"
        path.write_text(text)
        paths.append(str(path))
        tables[f"sweep{k:03d}"] = tomllib.loads(text)
    cmd = [sys.executable, "-m", "c3d_asv.cli", "reproduce", "--tests", ",".join(paths), "--seeds", str(args.seeds),
           "--jobs", str(args.jobs), "--out", str(out / "study"), "--no-progress"]
    subprocess.run(cmd, check=False, stdout=subprocess.DEVNULL)
    results = json.loads((out / "study" / "results.json").read_text())
    print(json.dumps(summarise(results, tables), indent=2))


if __name__ == "__main__":
    main()
