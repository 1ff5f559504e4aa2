"""Load any saved Koopman model by looking at the file's content."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

from c3d_asv.errors import ModelFileError

__all__ = ["load_model"]


def load_model(path: str | os.PathLike):
    """Load a :class:`~c3d_asv.koopman.dkr.DeepKoopman` (torch archive) or a DMDc/EDMDc (``.npz``).

    Raises
    ------
    ModelFileError
        If the file is missing or is not a model written by this package.
    """
    from c3d_asv.koopman.dkr import DeepKoopman
    from c3d_asv.koopman.linear import load_linear

    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    try:
        with zipfile.ZipFile(path) as zf:
            names = zf.namelist()
    except (zipfile.BadZipFile, OSError):
        raise ModelFileError(f"{path}: not a model file (not an archive; truncated or corrupted?)") from None
    if any(n.endswith("format.npy") for n in names):
        return load_linear(path)
    return DeepKoopman.load(path)
