"""Copying detectors whose state lives in one packed float array with named views."""

from __future__ import annotations

import copy as _copy

import numpy as np

__all__ = ["PackedStateCopy"]


class PackedStateCopy:
    """Mixin: ``copy()`` / ``deepcopy`` for a detector whose state is the float64 array
    ``_fs`` with views ``_views`` (name -> view into ``_fs``) and ``_out`` (the ``"out"`` view),
    the layout the compiled kernels update in place. The copy gets its own array and views
    at the same offsets; parameters are shared (they are frozen)."""

    def __deepcopy__(self, memo: dict):
        new = object.__new__(type(self))
        for key, value in self.__dict__.items():
            if key in ("_views", "_out", "_params") or callable(value):
                continue
            new.__dict__[key] = value.copy() if isinstance(value, np.ndarray) else value
        new._params = self._params
        if getattr(self, "_fs", None) is not None and hasattr(self, "_views"):
            new._views = {}
            for name, view in self._views.items():
                off = (view.__array_interface__["data"][0] - self._fs.__array_interface__["data"][0]) // 8
                new._views[name] = new._fs[off:off + view.size].reshape(view.shape)
            new._out = new._views["out"]
        else:
            new._out = self._out.copy()
        return new

    def copy(self):
        """An independent copy with the same state (e.g. a primed detector per stream)."""
        return _copy.deepcopy(self)
