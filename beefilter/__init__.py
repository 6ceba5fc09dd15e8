"""beefilter: per-cell brood maps of a honeybee comb from robot scans (Janota et al.).

The names below are imported on first use, so that ``import beefilter`` (and so every
command line run, ``beefilter --help`` included) does not import JAX until something needs it.
"""
from __future__ import annotations

import importlib
import sys
import types

# exported name -> the module that defines it
_EXPORTS = {"Observations": "observations", "Gates": "params", "ModelParams": "params",
            "load_params": "params", "save_params": "params", "ReplayResult": "replay",
            "daily_counts": "replay", "replay": "replay", "CLASS_NAMES": "states",
            "NUM_CLASSES": "states", "NUM_STATES": "states", "STATE_NAMES": "states"}

__all__ = list(_EXPORTS)
__version__ = "0.1.0"


def __getattr__(name: str):
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))


class _Package(types.ModuleType):
    """The package, where ``beefilter.replay`` stays the function ``replay``: importing the
    submodule of that name would otherwise bind the module in its place (the import system
    sets a loaded submodule as an attribute of its package)."""

    def __setattr__(self, name, value):
        if isinstance(value, types.ModuleType) and _EXPORTS.get(name) == name:
            return
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package
