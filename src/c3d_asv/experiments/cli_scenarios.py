"""``c3d scenarios list | show NAME | validate FILE``."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from c3d_asv.errors import ScenarioError
from c3d_asv.experiments.scenario import builtin_names, builtin_text, load_scenario

__all__ = ["register"]


def _list(args: argparse.Namespace) -> int:
    for name in builtin_names():
        s = load_scenario(name)
        print(f"{name:26s} {s.description}")
    return 0


def _show(args: argparse.Namespace) -> int:
    if args.name in builtin_names():
        print(builtin_text(args.name), end="")
        return 0
    path = Path(args.name)
    if not path.exists():
        raise ScenarioError(f"scenarios show: {args.name!r} is neither a built-in scenario "
                            f"({', '.join(builtin_names())}) nor a file")
    if not path.is_file():
        raise ScenarioError(f"scenarios show: {args.name}: not a file")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"scenarios show: {args.name}: not a UTF-8 text file (byte {exc.start})") from None
    except OSError as exc:
        raise ScenarioError(f"scenarios show: {args.name}: cannot read ({exc.strerror or exc})") from None
    if "\x00" in text:
        raise ScenarioError(f"scenarios show: {args.name}: not a text file (it holds NUL bytes)")
    print(text, end="")
    return 0


def _validate(args: argparse.Namespace) -> int:
    from c3d_asv.fleet.scenario import is_fleet_file, load_fleet

    if is_fleet_file(args.file):
        f = load_fleet(args.file)
        changes = sum(len(v.changes) for v in f.vessels)
        print(f"{args.file}: ok: fleet {f.name!r}, {f.duration_s:g} s, {len(f.vessels)} vessels "
              f"({', '.join(f.vessel_names)}), {changes} change(s), safety radius {f.separation.safety_radius_m:g} m")
        return 0
    s = load_scenario(args.file)
    goal = f"({s.goal[0]:g} m, {s.goal[1]:g} m, {math.degrees(s.goal[2]):g} deg)"
    print(f"{args.file}: ok: {s.name!r}, {s.duration_s:g} s, goal {goal}, "
          f"{len(s.changes)} change(s), {len(s.faults)} fault(s)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("scenarios", help="list, show and validate scenario files")
    ssub = p.add_subparsers(dest="scenarios_command", required=True, metavar="ACTION")
    ssub.add_parser("list", help="list the built-in scenarios").set_defaults(func=_list)
    show = ssub.add_parser("show", help="print a scenario's TOML")
    show.add_argument("name", help="built-in name or path")
    show.set_defaults(func=_show)
    val = ssub.add_parser("validate", help="validate a scenario file or a fleet file")
    val.add_argument("file", help="path to a TOML scenario or fleet file")
    val.set_defaults(func=_validate)
