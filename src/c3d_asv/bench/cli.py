"""``c3d bench NAME [--json] [--quick]``: benchmarks print JSON.

Each benchmark is a module ``c3d_asv.bench.NAME`` with ``run(*, quick: bool) -> dict``.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pkgutil

import c3d_asv.bench as _pkg

__all__ = ["register", "available"]


def available() -> list[str]:
    """Names of the benchmarks that exist."""
    return sorted(m.name for m in pkgutil.iter_modules(_pkg.__path__) if m.name != "cli" and not m.name.startswith("_"))


def _run(args: argparse.Namespace) -> int:
    names = available() if args.name == "all" else [args.name]
    from c3d_asv.errors import C3DInputError

    if args.name != "all" and args.name not in available():
        raise C3DInputError(f"bench: unknown benchmark {args.name!r}; known: {', '.join(available())}, all")
    out = {}
    for name in names:
        out[name] = importlib.import_module(f"c3d_asv.bench.{name}").run(quick=args.quick)
    result = out[names[0]] if len(names) == 1 else out
    print(json.dumps(result, indent=None if args.json else 2, sort_keys=False))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark and print JSON")
    p.add_argument("name", help="benchmark name (sim, koopman, detection, control, ros) or 'all'")
    p.add_argument("--json", action="store_true", help="compact JSON on one line")
    p.add_argument("--quick", action="store_true", help="shorter measurement")
    p.set_defaults(func=_run)
