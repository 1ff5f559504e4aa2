"""The ``c3d`` command.

Each sub-command lives beside the layer it serves and registers itself through a
``register(subparsers)`` function listed in :data:`COMMAND_MODULES`. Errors caused by user
input (:class:`~c3d_asv.errors.C3DInputError`) are printed as one line with exit code 2, and
so are the command line's own (a bad option or value: :class:`~c3d_asv.cli_types.OneLineParser`).
An ``OSError`` that reaches :func:`main` (a file that could not be read or written) is one
line naming the file, exit code 2; the commands check their output paths before they start
(:func:`~c3d_asv.cli_types.output_folder`), so this is the last resort, not the check.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from c3d_asv.cli_types import OneLineParser
from c3d_asv.errors import C3DInputError
from c3d_asv.io import describe_os_error

__all__ = ["main", "build_parser"]

#: Modules that each define ``register(subparsers)``.
COMMAND_MODULES: tuple[str, ...] = (
    "c3d_asv.experiments.cli_scenarios",
    "c3d_asv.bench.cli",
    "c3d_asv.koopman.cli",
    "c3d_asv.experiments.cli_study",
    "c3d_asv.ros.cli",
    "c3d_asv.fleet.cli",
)


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser with every registered sub-command."""
    parser = OneLineParser(
        prog="c3d",
        description="Station keeping for ASVs with change point detection and deep Koopman learning.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``c3d`` command; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code = args.func(args)
    except C3DInputError as exc:
        print(f"c3d: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except OSError as exc:  # after BrokenPipeError, one of its kind
        print(f"c3d: error: {describe_os_error(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("c3d: interrupted", file=sys.stderr)
        return 130
    return int(code or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
