"""Commands ``c3d collect``, ``c3d train``, ``c3d evaluate`` and ``c3d identify``.

- ``c3d collect SCENARIO --duration S --out FILE [--seed N]``: random-walk excitation on the
  scenario's plant (its changes and faults included unless ``--nominal``), transitions saved
  as ``.npz`` or ``.csv`` (format in :mod:`c3d_asv.koopman.data`); or
  ``c3d collect --from-bag RUN.bag --out FILE``: the transitions of a recorded ROS bag.
- ``c3d train DATA --out MODEL [--model dkr|dmdc|edmdc]`` or ``c3d train --from-bag BAG ...``:
  fit a model and save it; prints a JSON summary.
- ``c3d evaluate MODEL DATA [--plot FILE]``: multi-step open-loop prediction errors (JSON) and
  optionally a figure of predicted against measured velocities.
- ``c3d identify SCENARIO [--plot FILE]``: forward-thrust step test, two-pole plus delay fit
  (JSON) with its Bode plot, and a random walk whose bandwidth covers the fitted vessel pole.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from c3d_asv.cli_types import (delay_steps, duration, epoch_count, excitation_std, output_file, positive_float,
                               positive_int_list, seed)
from c3d_asv.errors import C3DInputError, DataError

__all__ = ["register", "BAG_READER"]

#: Where ``c3d train --from-bag`` finds its bag reader: ``"module:function"`` taking the bag
#: path (and ``control_dt=``) and returning a TransitionSet.
BAG_READER = "c3d_asv.ros.bags:transitions_from_bag"


def _check_out(path: str, suffixes: tuple[str, ...], what: str) -> Path:
    p = Path(path)
    if suffixes and p.suffix.lower() not in suffixes:
        raise C3DInputError(f"{what} {p}: suffix must be one of {', '.join(suffixes)}")
    if p.parent and not p.parent.exists():
        raise C3DInputError(f"{what} {p}: folder {p.parent} does not exist")
    return p


def _collect(args: argparse.Namespace) -> int:
    from c3d_asv.excitation import RandomWalk, RandomWalkParams
    from c3d_asv.experiments.scenario import load_scenario
    from c3d_asv.koopman.data import collect

    out = _check_out(args.out, (".npz", ".csv"), "--out")
    if args.from_bag is not None:
        data = _read_bag(args.from_bag, args.control_dt)
        data.save(out)
        print(json.dumps({"out": str(out), "transitions": len(data), "dt": data.dt, "bag": str(args.from_bag),
                          "segments": len(data.segments())}))
        return 0
    if args.scenario is None or args.duration is None:
        raise C3DInputError("collect: give SCENARIO and --duration, or --from-bag BAG")
    scenario = load_scenario(args.scenario)
    plant = scenario.make_plant(changes=not args.nominal, faults=not args.nominal)
    seed = scenario.seed if args.seed is None else args.seed
    params = RandomWalkParams(corner_hz=args.corner_hz, std=args.std)
    n = int(round(args.duration / plant.control_dt))
    commands = RandomWalk(params).generate(n_steps=n, control_dt=plant.control_dt, seed=seed)
    data = collect(plant, commands, seed=seed, initial_pose=scenario.initial_pose)
    data.save(out)
    print(json.dumps({"out": str(out), "transitions": len(data), "dt": data.dt, "seed": seed,
                      "scenario": scenario.name, "excitation": {"corner_hz": params.corner_hz, "std": params.std}}))
    return 0


def _read_bag(bag: str, control_dt: float):
    import importlib

    module_name, _, func_name = BAG_READER.partition(":")
    try:
        reader = getattr(importlib.import_module(module_name), func_name)
    except (ImportError, AttributeError) as exc:
        raise C3DInputError(f"--from-bag needs {BAG_READER} ({exc}); install the 'bags' extra") from None
    return reader(bag, control_dt=control_dt)


def _train(args: argparse.Namespace) -> int:
    from c3d_asv.koopman.data import TransitionSet
    from c3d_asv.koopman.dkr import DeepKoopman, DKRParams
    from c3d_asv.koopman.linear import DMDc, EDMDc, EDMDcParams

    out = _check_out(args.out, (), "--out")
    if (args.data is None) == (args.from_bag is None):
        raise C3DInputError("train: give exactly one of DATA or --from-bag BAG")
    data = TransitionSet.load(args.data) if args.data is not None else _read_bag(args.from_bag, args.control_dt)
    if len(data) == 0:
        raise DataError(f"train: {args.data or args.from_bag} holds no transitions")
    if args.model == "dkr":
        kw = {"seed": args.seed}
        if args.epochs is not None:
            kw["epochs"] = args.epochs
        if args.max_wall_s is not None:
            kw["max_wall_s"] = args.max_wall_s
        kw.update(input_map=args.input_map, input_delay_steps=args.input_delay_steps)
        model = DeepKoopman(DKRParams(**kw)).fit(data, progress=args.progress and sys.stderr.isatty())
    elif args.input_map != "linear":
        raise C3DInputError("train: --input-map monotone is learned by the DKR only (--model dkr)")
    elif args.model == "dmdc":
        model = DMDc(input_delay_steps=args.input_delay_steps).fit(data)
    else:
        model = EDMDc(EDMDcParams(degree=args.degree, input_delay_steps=args.input_delay_steps)).fit(data)
    model.save(out)
    summary = {"out": str(out), "model": args.model, "transitions": len(data), "r": int(model.A.shape[0])}
    if args.model == "dkr":
        h = model.history
        summary.update({"epochs_run": len(h.train_loss), "best_epoch": h.best_epoch, "stopped": h.stopped,
                        "wall_s": round(h.wall_s, 3)})
    print(json.dumps(summary))
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from c3d_asv.koopman.data import TransitionSet
    from c3d_asv.koopman.io import load_model
    from c3d_asv.koopman.metrics import prediction_report

    plot = _check_out(args.plot, (".png", ".pdf", ".svg"), "--plot") if args.plot else None
    model = load_model(args.model)
    data = TransitionSet.load(args.data)
    learnt_dt = (getattr(model, "meta", None) or {}).get("dt")  # a DKR file records its data's period
    if isinstance(learnt_dt, (int, float)) and math.isfinite(learnt_dt) and learnt_dt > 0 \
            and math.isfinite(data.dt) and abs(data.dt - learnt_dt) > 0.01 * learnt_dt:
        raise DataError(f"{args.data}: control period {data.dt:g} s, but {args.model} was learnt at "
                        f"{learnt_dt:g} s; its one-step predictions are of that period")
    longest = max((e - s for s, e in data.segments()), default=0)
    hs = tuple(h for h in args.horizons if h <= longest)
    if not hs:
        raise DataError(f"{args.data}: no segment is long enough for horizons {list(args.horizons)} (longest {longest})")
    rep = prediction_report(model, data, horizons=hs)
    rep["horizons"] = {str(h): v for h, v in rep["horizons"].items()}
    rep["model"] = str(args.model)
    if plot is not None:
        from c3d_asv.koopman.plots import plot_predictions

        plot_predictions(model, data, path=plot, horizon=max(hs))
        rep["plot"] = str(plot)
    print(json.dumps(rep, indent=None if args.json else 2))
    return 0


def _identify(args: argparse.Namespace) -> int:
    from c3d_asv.excitation import RandomWalkParams
    from c3d_asv.excitation.step_response import fit_step_response, run_step_test
    from c3d_asv.experiments.scenario import load_scenario

    plot = _check_out(args.plot, (".png", ".pdf", ".svg"), "--plot") if args.plot else None
    scenario = load_scenario(args.scenario)
    plant = scenario.make_plant(changes=False, faults=False)
    test = run_step_test(plant, command=args.command, duration_s=args.duration, seed=scenario.seed,
                         initial_pose=scenario.initial_pose)
    fit = fit_step_response(test)
    slow, fast = fit.poles_hz
    rw = RandomWalkParams.covering(vessel_pole_hz=slow, thruster_pole_hz=fast)
    out = {"scenario": scenario.name, "fit": fit.to_dict(),
           "random_walk": {"corner_hz": rw.corner_hz, "std": rw.std, "hold_s": rw.hold_s,
                           "bandwidth_hz": rw.bandwidth_hz()}}
    if plot is not None:
        from c3d_asv.excitation.plots import plot_step_response

        plot_step_response(test, fit, path=plot)
        out["plot"] = str(plot)
    print(json.dumps(out))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``collect``, ``train``, ``evaluate`` and ``identify`` to the ``c3d`` command."""
    p = sub.add_parser("collect", help="record random-walk transitions on a scenario's plant")
    p.add_argument("scenario", nargs="?", default=None, help="built-in scenario name or TOML file")
    p.add_argument("--duration", type=duration, default=None,
                   help="length of the recording, s (at most 86400, one day)")
    p.add_argument("--from-bag", default=None, metavar="BAG",
                   help="turn a recorded ROS bag (state and thrust topics) into transitions instead")
    p.add_argument("--control-dt", type=positive_float, default=0.1, help="control period for --from-bag, s")
    p.add_argument("--out", required=True, type=output_file, help="output file (.npz or .csv)")
    p.add_argument("--seed", type=seed, default=None, help="seed (default: the scenario's)")
    p.add_argument("--corner-hz", type=positive_float, default=0.2, help="random-walk corner frequency, Hz")
    p.add_argument("--std", type=excitation_std, default=0.55,
                   help="random-walk standard deviation of the commands (in [-1, 1]) before saturation, in "
                        "(0, 2] (default 0.55: about 7 %% of the samples saturate)")
    p.add_argument("--nominal", action="store_true", help="leave out the scenario's changes and faults")
    p.set_defaults(func=_collect)

    p = sub.add_parser("train", help="fit a Koopman model (DKR, DMDc, EDMDc) to transitions")
    p.add_argument("data", nargs="?", default=None, help="transition file (.npz or .csv)")
    p.add_argument("--from-bag", default=None, metavar="BAG", help="read transitions from a ROS bag instead")
    p.add_argument("--control-dt", type=positive_float, default=0.1, help="control period for --from-bag, s")
    p.add_argument("--out", required=True, type=output_file, help="model file to write")
    p.add_argument("--model", choices=("dkr", "dmdc", "edmdc"), default="dkr")
    p.add_argument("--epochs", type=epoch_count, default=None, help="DKR: maximum epochs")
    p.add_argument("--max-wall-s", type=positive_float, default=None, help="DKR: wall-clock limit, s")
    p.add_argument("--seed", type=seed, default=0, help="DKR: initialisation seed")
    p.add_argument("--degree", type=int, choices=(2, 3, 4), default=2, help="EDMDc: polynomial degree")
    p.add_argument("--input-map", choices=("linear", "monotone"), default="linear",
                   help="DKR: B a (eq. (3)) or B h(a) with a learned monotone h per thruster")
    p.add_argument("--input-delay-steps", type=delay_steps, default=0,
                   help="past commands in the lifted state (round(input delay / control period))")
    p.add_argument("--progress", action="store_true", help="show a progress bar")
    p.set_defaults(func=_train)

    p = sub.add_parser("evaluate", help="multi-step prediction errors of a model on transitions")
    p.add_argument("model", help="model file written by c3d train")
    p.add_argument("data", help="transition file (.npz or .csv)")
    p.add_argument("--horizons", type=positive_int_list, default=(1, 10, 50, 100), help="steps, comma separated")
    p.add_argument("--plot", type=output_file, default=None,
                   help="figure of predicted against measured velocities (.png, .pdf or .svg)")
    p.add_argument("--json", action="store_true", help="compact JSON on one line")
    p.set_defaults(func=_evaluate)

    p = sub.add_parser("identify", help="step-response identification (two poles and a delay)")
    p.add_argument("scenario", help="built-in scenario name or TOML file")
    p.add_argument("--command", type=float, default=1.0, help="step command in (0, 1]")
    p.add_argument("--duration", type=duration, default=40.0,
                   help="recording after the step, s (at most 86400, one day)")
    p.add_argument("--plot", type=output_file, default=None,
                   help="figure: step response and Bode plot (.png, .pdf or .svg)")
    p.set_defaults(func=_identify)
