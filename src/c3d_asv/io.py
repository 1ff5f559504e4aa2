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

__all__ = ["atomic_write", "atomic_write_text", "atomic_write_json", "atomic_savefig", "source_digest"]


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
