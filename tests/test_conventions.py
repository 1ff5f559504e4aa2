"""Conventions of the source itself."""

from __future__ import annotations

import warnings
from pathlib import Path

import c3d_asv

_ROOT = Path(c3d_asv.__file__).resolve().parent


def test_every_module_compiles_without_a_warning():
    # e.g. an invalid escape sequence in a docstring (``\lambda`` in a non-raw string): Python
    # warns only when it compiles the file, so a cached bytecode hides it from every other test
    found = []
    for path in sorted(_ROOT.rglob("*.py")):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            compile(path.read_text(encoding="utf-8"), str(path), "exec")
        found += [f"{path.relative_to(_ROOT)}:{w.lineno}: {w.message}" for w in caught]
    assert len(list(_ROOT.rglob("*.py"))) > 50
    assert found == []
