"""``c3d run`` (one run) and ``c3d reproduce`` (the paper's study).

``c3d run SCENARIO --controller NAME --seed N --out DIR`` writes ``DIR/metrics.json``,
``DIR/log.csv`` and ``DIR/trajectory.png`` and prints the main metrics as JSON.

``c3d reproduce [--seeds N] [--jobs J] [--out DIR] [--quick] [--executor local|dask]
[--scheduler ADDR] [--add-controller NAME=MODULE:FUNCTION]`` runs every test x controller x seed (resuming what ``DIR`` already
holds) and writes ``DIR/results.json``, ``DIR/report.md`` and ``DIR/figures/``. It exits
with 0 when every run finished, 1 when some raised (they are listed in the report and are
retried by the next call).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from c3d_asv.cli_types import (duration, named_factory, names, nonnegative_float, nonnegative_seed_count, output_file,
                               output_folder, pass_count, positive_int, seed, seed_count, seed_list)
from c3d_asv.errors import C3DInputError, ScenarioError

__all__ = ["register"]


_SHOWN = ("mean_distance_error_m", "std_distance_error_m", "mean_heading_error_deg", "std_heading_error_deg",
          "reached_at_s", "detection_delay_s", "false_alarms", "reason")


def _run(args: argparse.Namespace) -> int:
    from c3d_asv.experiments.run import run_scenario, write_run
    from c3d_asv.experiments.scenario import load_scenario
    from c3d_asv.experiments.study import build_controller

    scenario = load_scenario(args.scenario)
    plant = scenario.make_plant()
    if ":" in args.controller:  # a user's own controller, MODULE:FUNCTION as for reproduce --add-controller
        from c3d_asv.experiments.study import make_own_controller

        if args.detector_weather is not None or args.detector_logs is not None or args.velocity_lowpass:
            raise ScenarioError("--detector-weather, --detector-logs and --velocity-lowpass: apply to the built-in "
                                "controllers only; set them in your controller factory")

        controller = make_own_controller(args.controller, args.controller.partition(":")[2], scenario=scenario,
                                         plant=plant, seed=args.seed, quick=False)
    else:
        controller = build_controller(args.controller, scenario=scenario, plant=plant, seed=args.seed, quick=False,
                                      detector_weather=args.detector_weather, detector_logs=args.detector_logs,
                                      velocity_lowpass_s=args.velocity_lowpass)
    result = run_scenario(scenario, controller, seed=args.seed, duration_s=args.duration, plant=plant)
    out = write_run(result, out_dir=args.out, goal=scenario.goal)
    shown = {k: result.metrics.get(k) for k in _SHOWN}
    shown["out"] = str(out)
    print(json.dumps(shown))
    return 0


def _reproduce(args: argparse.Namespace) -> int:
    from c3d_asv.experiments.executors import make_executor
    from c3d_asv.experiments.study import PAPER_CONTROLLERS, PAPER_TESTS, StudyConfig, run_study

    n_seeds = args.seeds if args.seeds is not None else (1 if args.quick else 10)
    duration = args.duration if args.duration is not None else (80.0 if args.quick else None)
    extra = tuple(args.add_controller)
    controllers = tuple(args.controllers or PAPER_CONTROLLERS)
    controllers += tuple(name for name, _ in extra if name not in controllers)
    config = StudyConfig(
        tests=args.tests or PAPER_TESTS,
        controllers=controllers,
        controller_factories=extra,
        seeds=tuple(range(n_seeds)),
        duration_s=duration,
        artefact_seeds=args.artefact_seeds,
        quick=bool(args.quick),
    )
    _check_controllers(config, added=extra, named=args.controllers or ())
    executor = make_executor(args.executor, jobs=args.jobs, scheduler=args.scheduler)
    outcome = run_study(config, out_dir=args.out, executor=executor, progress=not args.no_progress)
    passed = sum(1 for g in _goals(outcome) if g["pass"] is True)
    failed = sum(1 for g in _goals(outcome) if g["pass"] is False)
    skipped = outcome.runs_not_made
    print(f"{outcome.computed} runs computed, {outcome.reused} reused, {len(outcome.failures)} failed"
          + (f", {skipped} not run (report.md says why)" if skipped else "")
          + f" in {outcome.total_wall_s:.1f} s; goals: {passed} pass, {failed} fail", file=sys.stderr)
    print(f"results: {outcome.results}\nreport:  {outcome.report}\nfigures: {Path(args.out) / 'figures'}")
    for msg in outcome.figure_problems:
        print(f"figure not made: {msg}", file=sys.stderr)
    return 1 if outcome.failures else 0


def _check_controllers(config, *, added: tuple[tuple[str, str], ...], named: tuple[str, ...]) -> None:
    """Refuse, before any run, a controller the study could only fail on.

    ``--controllers`` must name built-in or added controllers; an ``--add-controller`` NAME
    must not be a built-in's (it would replace it under the built-in's name); its factory must
    import, be callable, and build a controller with the contract, tried once here for the
    first test and seed (``quick=True``: a check, not a run).

    Raises
    ------
    C3DInputError
        One line naming the option and what is wrong.
    """
    from c3d_asv.control.factory import CONTROLLER_NAMES
    from c3d_asv.experiments.study import load_tests, make_own_controller

    for name, path in added:
        if name in CONTROLLER_NAMES:
            raise C3DInputError(f"--add-controller {name}={path}: {name!r} is a built-in controller; give yours "
                                f"another name (built-in: {', '.join(CONTROLLER_NAMES)})")
    known = (*CONTROLLER_NAMES, *(name for name, _ in added))
    unknown = [name for name in named if name not in known]
    if unknown:
        raise C3DInputError(f"--controllers: unknown {', '.join(map(repr, unknown))}; known: {', '.join(known)}"
                            + ("" if added else " (add your own with --add-controller NAME=MODULE:FUNCTION)"))
    if not added:
        return
    scenario = load_tests(config.tests[:1])[0]
    for name, path in added:
        make_own_controller(path, name, scenario=scenario, plant=scenario.make_plant(), seed=config.seeds[0],
                            quick=True, what=f"--add-controller {name}={path}")


def _goals(outcome) -> list[dict]:
    if outcome.results is None:
        return []
    try:
        return json.loads(Path(outcome.results).read_text(encoding="utf-8")).get("goals", [])
    except (OSError, json.JSONDecodeError):
        return []


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``run``, ``reproduce`` and ``tune`` to the ``c3d`` command."""
    p = sub.add_parser("run", help="one station-keeping run: metrics.json, log.csv, trajectory.png")
    p.add_argument("scenario", help="built-in scenario name or scenario file (.toml)")
    p.add_argument("--controller", required=True,
                   help="pid, c3d-nominal, c3d or oracle, or your own as MODULE:FUNCTION (see reproduce "
                        "--add-controller; FUNCTION gets its own name)")
    p.add_argument("--seed", type=seed, default=0, help="seed of the plant noise (default 0)")
    p.add_argument("--out", required=True, type=output_folder, help="output folder")
    p.add_argument("--duration", type=duration, default=None,
                   help="override the scenario's duration, s (at most 86400, one day)")
    p.add_argument("--detector-weather", choices=("tuning", "operating"), default=None,
                   help="c3d: calibrate the change detector in the tuning problems' breezes or in the "
                        "scenario's own wind, gusts, waves and current (default: the scenario file's "
                        "[controller.calibration] weather, else operating)")
    p.add_argument("--detector-logs", default=None, metavar="FILE",
                   help="c3d: calibrate the residual test's thresholds on this transition file of the boat's "
                        "nominal operation (.npz or .csv, e.g. from c3d collect --from-bag; default: the "
                        "scenario file's [controller.calibration] logs, else none)")
    p.add_argument("--velocity-lowpass", type=nonnegative_float, default=0.0, metavar="S",
                   help="cascade controllers: time constant of a low-pass on the velocity the inner loop feeds "
                        "back, s (default 0: off; about 0.14 halves how much the thruster commands change "
                        "per period, at some cost in accuracy)")
    p.set_defaults(func=_run)

    q = sub.add_parser("reproduce", help="the paper's study: tests x controllers x seeds, report and figures")
    q.add_argument("--seeds", type=seed_count, default=None,
                   help="number of evaluation seeds, 0..N-1 (default 10; 1 with --quick; below 1000, where the "
                        "tuning seeds start)")
    q.add_argument("--jobs", type=positive_int, default=None, help="local worker processes (default: all cores)")
    q.add_argument("--out", type=output_folder, default="results", help="output folder (default results/)")
    q.add_argument("--quick", action="store_true", help="CI mode: one seed, runs of 80 s")
    q.add_argument("--executor", choices=("local", "dask"), default="local", help="where runs execute")
    q.add_argument("--scheduler", default=None, help="Dask scheduler address (with --executor dask)")
    q.add_argument("--tests", type=names, default=None, help="comma-separated subset of tests (default: all 8)")
    q.add_argument("--controllers", type=names, default=None,
                   help="comma-separated subset of controllers: pid, c3d-nominal, c3d, oracle and the added ones")
    q.add_argument("--add-controller", type=named_factory, action="append", default=[], metavar="NAME=MODULE:FUNCTION",
                   help="your own controller beside the project's, on the same tests and seeds: "
                        "FUNCTION(name, *, scenario, plant, seed, quick) returns it (MODULE importable, "
                        "e.g. on PYTHONPATH; repeatable). NAME: letters, digits, -, _, ., not a built-in's; "
                        "FUNCTION is tried once on the first test before the study starts")
    q.add_argument("--duration", type=duration, default=None,
                   help="override every run's duration, s (at most 86400, one day)")
    q.add_argument("--artefact-seeds", type=seed_list, default=(0,),
                   help="comma-separated seeds whose runs also write log.csv and trajectory.png (default 0)")
    q.add_argument("--no-progress", action="store_true", help="no progress bar")
    q.set_defaults(func=_reproduce)

    t = sub.add_parser("tune", help="tune a part of the controller settings for a scenario file's vessel")
    t.add_argument("scenario", help="built-in scenario name or scenario file (.toml): its vessel is used")
    t.add_argument("--part", required=True, choices=("outer", "lqr", "oracle_lqr", "pid"),
                   help="outer and lqr are scored with c3d-nominal, oracle_lqr with the oracle, pid with the PID")
    t.add_argument("--seeds", type=nonnegative_seed_count, default=12,
                   help="random tuning problems on the nominal vessel, seeds from 1000 (default 12)")
    t.add_argument("--changed", type=nonnegative_seed_count, default=0,
                   help="problems on randomly changed vessels, seeds from 1100 (default 0)")
    t.add_argument("--launch", type=nonnegative_seed_count, default=0,
                   help="problems on vessels changed on shore and retrained by hand, seeds from 1200 (default 0)")
    t.add_argument("--passes", type=pass_count, default=2, help="sweeps over the fields (default 2)")
    t.add_argument("--holdout", type=nonnegative_seed_count, default=12,
                   help="nominal problems not searched on (seeds from 1500) that score the start and the result "
                        "afterwards (default 12; 0: none)")
    t.add_argument("--fields", type=names, default=None, help="comma-separated subset of the part's searched fields")
    t.add_argument("--out", type=output_file, default=None,
                   help="write the [controller.PART] table there (TOML, to paste into the scenario file)")
    t.add_argument("--quiet", action="store_true", help="no line per evaluation on stderr")
    t.set_defaults(func=_tune)


#: The first tuning seed of each kind of ``c3d tune`` problem (its option's name).
_TUNE_FIRST_SEED = {"seeds": 1000, "changed": 1100, "launch": 1200, "holdout": 1500}


def _tune(args: argparse.Namespace) -> int:
    from c3d_asv.experiments.scenario import load_scenario
    from c3d_asv.experiments.tune import toml_table, tune_part
    from c3d_asv.io import atomic_write

    # each kind of problem's seeds: from its first, and the searched ones below the held-out ones
    seeds = {}
    for option, count in (("seeds", args.seeds), ("changed", args.changed), ("launch", args.launch),
                          ("holdout", args.holdout)):
        first = _TUNE_FIRST_SEED[option]
        last = 2000 if option == "holdout" else _TUNE_FIRST_SEED["holdout"]
        if first + count > last:
            raise C3DInputError(f"--{option}: at most {last - first} (its tuning seeds start at {first} and must stay "
                                f"below {last}{', where the held-out ones start' if option != 'holdout' else ''}), "
                                f"got {count}")
        seeds[option] = range(first, first + count)
    scenario = load_scenario(args.scenario)
    log = None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True))
    result = tune_part(scenario, part=args.part, seeds=seeds["seeds"], changed_seeds=seeds["changed"],
                       launch_seeds=seeds["launch"], passes=args.passes, fields=args.fields,
                       holdout_seeds=seeds["holdout"], log=log)
    command = (f"c3d tune {args.scenario} --part {args.part} --seeds {args.seeds} --changed {args.changed} "
               f"--launch {args.launch} --passes {args.passes} --holdout {args.holdout}"
               + (f" --fields {','.join(args.fields)}" if args.fields else ""))
    table = toml_table(result, command=command)
    if args.out is not None:
        atomic_write(args.out, lambda f: f.write(table.encode("utf-8")))
    print(json.dumps({"part": result.part, "controller": result.controller, "problems": result.problems,
                      "start_objective": result.start_objective, "objective": result.objective,
                      "holdout_start_objective": result.holdout_start, "holdout_objective": result.holdout,
                      "changed": {k: list(v) if isinstance(v, tuple) else v for k, v in result.changed.items()},
                      "out": str(args.out) if args.out is not None else None}))
    return 0
