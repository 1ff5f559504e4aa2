"""Value types of the ``c3d`` command line (``argparse`` ``type=`` callables).

Each one turns the text of an option into a value or raises
:class:`argparse.ArgumentTypeError` with a short reason; ``argparse`` then prints one line
naming the option and exits with code 2. One set for every sub-command, so that the same
kind of value is checked, and refused, the same way everywhere. :class:`OneLineParser` is the
parser every ``c3d`` command uses: its errors are that one line, without the usage block.

Sizes have upper bounds, so that a typo cannot ask for memory or time no run needs: a run
lasts at most :data:`MAX_DURATION_S` (one day), a study or a tuning takes at most
:data:`MAX_SEEDS` seeds.

Examples
--------
>>> positive_float("0.5"), nonnegative_float("0"), seed("7"), seed_list("1, 2,3")
(0.5, 0.0, 7, (1, 2, 3))
>>> positive_float("nan")
Traceback (most recent call last):
...
argparse.ArgumentTypeError: must be a finite number > 0, got 'nan'
>>> duration("1e9")
Traceback (most recent call last):
...
argparse.ArgumentTypeError: must be a finite number in (0, 86400] (s; at most one day), got '1e9'
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

__all__ = ["OneLineParser", "positive_float", "nonnegative_float", "positive_int", "nonnegative_int", "seed",
           "seed_list", "positive_int_list", "names", "named_factory", "duration", "seed_count",
           "nonnegative_seed_count", "excitation_std", "factory_path", "output_folder", "output_file", "MAX_DURATION_S",
           "MAX_SEEDS", "MAX_EXCITATION_STD"]

_SEED_LIMIT = 2**32  # numpy's SeedSequence takes any size; the study's files keep seeds in 32 bits

#: Longest run, s (one day): the simulator and the run log hold every step of a run in memory.
MAX_DURATION_S = 86400.0
#: Most seeds (evaluation runs per test and controller, or tuning problems) one command takes.
MAX_SEEDS = 10_000
#: Largest stationary standard deviation of the random-walk excitation (commands are in
#: [-1, 1]: at 2 most samples already saturate, the walk is nearly bang-bang).
MAX_EXCITATION_STD = 2.0

#: A controller name a study may add: letters, digits, ``-``, ``_``, ``.`` (it names folders).
_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")


class OneLineParser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose errors are one line, ``PROG: error: MESSAGE``, exit code 2.

    ``argparse`` prints the usage block before the message; on a command with a dozen options
    that buries the one line that matters. ``--help`` still prints the usage. Sub-parsers made
    with ``add_subparsers`` are of the same class.
    """

    def error(self, message: str):  # noqa: D102 - argparse's signature
        self.exit(2, f"{self.prog}: error: {message.replace(chr(10), ' ')}\n")

    def parse_args(self, args=None, namespace=None):  # noqa: D102 - argparse's signature
        # An unknown option is found by the top parser; say which sub-command it was given to.
        _mark_commands(self)
        namespace, extras = self.parse_known_args(args, namespace)
        command = vars(namespace).pop(_COMMAND_KEY, self.prog)
        if extras:
            self.exit(2, f"{command}: error: unrecognized arguments: {' '.join(extras)}\n")
        return namespace


_COMMAND_KEY = "_c3d_command"


def _mark_commands(parser: argparse.ArgumentParser) -> None:
    """Give every sub-parser under ``parser`` a default that names it (its ``prog``)."""
    for action in parser._actions:  # noqa: SLF001 - argparse keeps its sub-parsers there
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            for sub in action.choices.values():
                sub.set_defaults(**{_COMMAND_KEY: sub.prog})
                _mark_commands(sub)


def _number(text: str, *, strictly_positive: bool) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and (value > 0.0 if strictly_positive else value >= 0.0)):
        raise argparse.ArgumentTypeError(
            f"must be a finite number {'>' if strictly_positive else '>='} 0, got {text!r}")
    return value


def _integer(text: str, *, low: int, high: int | None = None, high_text: str | None = None,
             closed: bool = False) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < low or (high is not None and value >= high):
        allowed = f">= {low}" if high is None else f"in [{low}, {high_text or high}{'' if closed else ')'}"
        raise argparse.ArgumentTypeError(f"must be {allowed}, got {value}")
    return value


def _bounded(text: str, *, high: float, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not (math.isfinite(value) and 0.0 < value <= high):
        raise argparse.ArgumentTypeError(f"must be a finite number in (0, {high:g}]{what}, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0 (durations, rates, periods)."""
    return _number(text, strictly_positive=True)


def nonnegative_float(text: str) -> float:
    """A finite number >= 0 (times that may be zero, filter constants where 0 is off)."""
    return _number(text, strictly_positive=False)


def positive_int(text: str) -> int:
    """A whole number >= 1 (counts)."""
    return _integer(text, low=1)


def nonnegative_int(text: str) -> int:
    """A whole number >= 0 (epochs, delays in steps)."""
    return _integer(text, low=0)


def pass_count(text: str) -> int:
    """Passes of a search: a whole number in [1, 1000]."""
    return _integer(text, low=1, high=1001, high_text="1000]", closed=True)


def delay_steps(text: str) -> int:
    """Past commands a model's lifted state carries: a whole number in [0, ``MAX_INPUT_DELAY_STEPS``]
    (imported when the option is given: the models' layer loads the learning libraries)."""
    from c3d_asv.koopman.base import MAX_INPUT_DELAY_STEPS as most

    return _integer(text, low=0, high=most + 1, high_text=f"{most}]", closed=True)


def epoch_count(text: str) -> int:
    """Epochs of a training: a whole number in [0, 100000]."""
    return _integer(text, low=0, high=100_001, high_text="100000]", closed=True)


def rate_hz(text: str) -> float:
    """A control or node rate, Hz: a finite number in (0, 1000]."""
    return _bounded(text, high=1000.0, what=" (Hz)")


def duration(text: str) -> float:
    """A run's duration, s: a finite number in (0, :data:`MAX_DURATION_S`] (one day)."""
    return _bounded(text, high=MAX_DURATION_S, what=" (s; at most one day)")


def excitation_std(text: str) -> float:
    """The random walk's stationary standard deviation: in (0, :data:`MAX_EXCITATION_STD`]."""
    return _bounded(text, high=MAX_EXCITATION_STD, what=" (of commands in [-1, 1])")


def seed_count(text: str) -> int:
    """A number of seeds: a whole number in [1, :data:`MAX_SEEDS`]."""
    return _integer(text, low=1, high=MAX_SEEDS + 1, high_text=f"{MAX_SEEDS}]", closed=True)


def nonnegative_seed_count(text: str) -> int:
    """A number of seeds that may be zero: a whole number in [0, :data:`MAX_SEEDS`]."""
    return _integer(text, low=0, high=MAX_SEEDS + 1, high_text=f"{MAX_SEEDS}]", closed=True)


def seed(text: str) -> int:
    """A random seed: a whole number in [0, 2^32)."""
    return _integer(text, low=0, high=_SEED_LIMIT, high_text="2^32")


def seed_list(text: str) -> tuple[int, ...]:
    """Comma-separated seeds (empty items ignored)."""
    return tuple(seed(x.strip()) for x in text.split(",") if x.strip())


def positive_int_list(text: str) -> tuple[int, ...]:
    """Comma-separated whole numbers >= 1, at least one (e.g. prediction horizons in steps)."""
    out = tuple(positive_int(x.strip()) for x in text.split(",") if x.strip())
    if not out:
        raise argparse.ArgumentTypeError(f"must list at least one whole number >= 1, got {text!r}")
    return out


def names(text: str) -> tuple[str, ...]:
    """Comma-separated names, at least one."""
    out = tuple(x.strip() for x in text.split(",") if x.strip())
    if not out:
        raise argparse.ArgumentTypeError("must name at least one")
    return out


def factory_path(text: str) -> str:
    """``package.module:function``: dotted Python names either side of one colon.

    Raises
    ------
    argparse.ArgumentTypeError
        Unless it reads so (``:``, ``mod:``, ``.mod:f``, ``a b:f`` do not).
    """
    module, sep, attr = text.strip().partition(":")
    if not sep or not attr.isidentifier() or not all(part.isidentifier() for part in module.split(".")):
        raise argparse.ArgumentTypeError(f"expected package.module:function, got {text!r}")
    return text.strip()


def named_factory(text: str) -> tuple[str, str]:
    """``NAME=package.module:function``: a controller name and the factory that makes it.

    ``NAME`` names the study's folders and table rows: letters, digits, ``-``, ``_`` and ``.``,
    not starting with ``.`` or ``-``.
    """
    name, sep, path = text.partition("=")
    name, path = name.strip(), path.strip()
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME=package.module:function, got {text!r}")
    if not _NAME.fullmatch(name):
        raise argparse.ArgumentTypeError(f"NAME {name!r}: use letters, digits, '-', '_' and '.' only (it names a "
                                         f"folder), not starting with '.' or '-'")
    try:
        return name, factory_path(path)
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"expected NAME=package.module:function, got {text!r}") from None


def output_folder(text: str) -> Path:
    """A folder to write results in: an existing folder, or one that can be created.

    Checked without creating anything (see :func:`c3d_asv.io.output_problem`), so that an
    unusable ``--out`` is refused before a long computation.
    """
    return _output(text, folder=True)


def output_file(text: str) -> Path:
    """A file to write: an existing file (replaced atomically) or one that can be created."""
    return _output(text, folder=False)


def _output(text: str, *, folder: bool) -> Path:
    from c3d_asv.io import output_problem

    if not text:
        raise argparse.ArgumentTypeError("must name a path")
    problem = output_problem(text, folder=folder)
    if problem is not None:
        raise argparse.ArgumentTypeError(f"{text}: {problem}")
    return Path(text)
