"""Files: atomic writes (a result or model is either absent or complete, never half-written)
and the digest of the package's own source that keys cached results."""

from __future__ import annotations

import functools
import hashlib
import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["atomic_write", "atomic_write_text", "atomic_write_json", "atomic_savefig", "source_digest",
           "output_problem", "describe_os_error"]


@functools.lru_cache(maxsize=None)
def source_digest(folders: tuple[str, ...]) -> str:
    """Hex digest (16 characters) of the ``*.py`` files in these sub-packages of ``c3d_asv``.

    Part of every cache key (nominal models, detector calibrations, study runs), so that a
    result made by other code is recomputed, not reused.
    """
    root = Path(__file__).parent
    h = hashlib.sha256()
    for folder in folders:
        for f in sorted((root / folder).glob("*.py")):
            h.update(f.name.encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def atomic_write(path: str | Path, writer: Callable[[Any], None], *, mode: str = "wb") -> Path:
    """Write ``path`` through ``writer(fileobj)`` into a temporary file, fsync, then rename.

    The temporary file lives in the same folder (so the rename is atomic on POSIX) and is
    removed if ``writer`` fails. The file gets the permissions of an ordinarily created one
    (``0o666`` less the process umask; the temporary file alone would be private, ``0o600``).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        if hasattr(os, "fchmod"):
            os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, mode) as fh:
            writer(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


@functools.lru_cache(maxsize=1)
def _umask() -> int:
    """The process umask (read once, by setting it and setting it back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Atomically write UTF-8 text."""
    return atomic_write(path, lambda fh: fh.write(text), mode="w")


def atomic_write_json(path: str | Path, data: Any) -> Path:
    """Atomically write JSON (indented, NaN refused: use None for missing values)."""
    text = json.dumps(data, indent=2, allow_nan=False, default=_default)
    return atomic_write_text(path, text + "\n")


def _default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def atomic_savefig(fig, path: str | Path, **kwargs: Any) -> Path:
    """Atomically save a matplotlib figure (format from the suffix)."""
    path = Path(path)
    fmt = path.suffix.lstrip(".") or "png"
    return atomic_write(path, lambda fh: fig.savefig(fh, format=fmt, **kwargs))


def output_problem(path: str | Path, *, folder: bool) -> str | None:
    """Why ``path`` cannot be written as an output folder (``folder=True``) or file, or None.

    Checked without leaving anything behind: an existing ``path`` must be a folder (a file, if
    ``folder`` is false); otherwise its nearest existing ancestor must be a folder. Where the
    output will be written (the folder itself, or the file's folder) is probed by creating and
    removing a temporary folder there, which also catches read-only and virtual file systems
    (``/proc``), whatever the process's privileges.

    Parameters
    ----------
    path : str or Path
        The output folder or file.
    folder : bool
        Whether ``path`` is a folder (created with its parents if missing) or a file
        (written atomically, its folder created if missing).

    Returns
    -------
    str or None
        A short reason, with the operating system's words where it refused, or None if the
        output can be written.
    """
    path = Path(path)
    if os.path.lexists(path):
        if folder and not path.is_dir():
            return "exists and is not a folder"
        if not folder and path.is_dir():
            return "is a folder, not a file"
        where = path if folder else path.absolute().parent
    else:
        where = path.absolute().parent
        while not os.path.lexists(where) and where != where.parent:
            where = where.parent
        if not where.is_dir():
            return f"cannot be created: {where} is a file, not a folder"
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".c3d-probe-", dir=where))
    except OSError as exc:
        return f"cannot be written: {where}: {exc.strerror or exc}"
    return None


def describe_os_error(exc: OSError) -> str:
    """One line for an ``OSError``: the file(s) it names and the operating system's reason.

    Examples
    --------
    >>> describe_os_error(PermissionError(13, "Permission denied", "/x/y"))
    '/x/y: Permission denied'
    >>> describe_os_error(OSError("no space"))
    'no space'
    """
    files = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f is not None)
    reason = exc.strerror or str(exc)
    return f"{files}: {reason}" if files else " ".join(reason.split())
