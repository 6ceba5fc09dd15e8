"""The model tables of the compiled replay and of a newly mapped cell's belief kept on disk, so
that a second run at the same parameters builds none of them (``replay.model_tables``,
``premap``).

Building them traces and lowers JAX programs in every fresh process, 0.2-0.5 s of a 2.7 s
``beefilter replay`` of a 7.5 million-row season here, even when JAX's persistent cache holds
the compiled programs (it looks them up by the lowered program).  The tables are a few
kilobytes, a function of the model, its parameters and its gates, and of the code that builds
them: the key hashes all three, the code as the bytes of every module of the package, so an
edited or upgraded package never reads tables an older one wrote.  Files are written to a
temporary name and renamed.  ``BEEFILTER_COMPILATION_CACHE=0`` turns this cache off too
(``beefilter.cache``); only models of ``beefilter.model.MODELS`` are kept (a model built in
Python may share a name and not its functions).
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .cache import cache_dir, caching_on

_PACKAGE = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=1)
def _code_hash() -> str:
    h = hashlib.sha256()
    for path in sorted(_PACKAGE.rglob("*.py")) + sorted(_PACKAGE.rglob("*.cc")) + sorted(_PACKAGE.rglob("*.h")):
        h.update(str(path.relative_to(_PACKAGE)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def key_of(what: dict) -> str | None:
    """The file name of the tables ``what`` describes (plain JSON: what they are a function
    of), with the package's code; None where the cache is off."""
    if not caching_on():
        return None
    return hashlib.sha256(json.dumps({**what, "code": _code_hash()}, sort_keys=True).encode()).hexdigest()


def tables_key(model, params, gates) -> str | None:
    """The key of the compiled replay's tables of ``model`` at ``params`` and ``gates``; None
    where they are not kept (the cache off, or a model not in ``MODELS``)."""
    from .model import MODELS

    if MODELS.get(model.name) is not model:
        return None
    return key_of({"kind": "replay", "model": model.name, "params": params_record(params),
                   "gates": {k: float(v) for k, v in dataclasses.asdict(gates).items()}})


def params_record(params) -> dict:
    return {k: float(v) for k, v in params.to_dict().items()}


def _path(key: str) -> Path:
    return cache_dir() / "tables" / f"{key}.npz"


def read_tables(key: str | None) -> dict | None:
    """The tables ``write_tables`` kept under ``key`` (arrays, None, and floats), or None (none
    kept, or unreadable)."""
    if key is None:
        return None
    try:
        with np.load(_path(key)) as f:
            out = {k: f[k] for k in f.files}
    except (OSError, ValueError, KeyError):
        return None
    tables = {k: float(v) if v.ndim == 0 else np.ascontiguousarray(v)
              for k, v in out.items() if not k.startswith("absent:")}
    tables.update({k[len("absent:"):]: None for k in out if k.startswith("absent:")})
    return tables


def kept_tables(key: str | None, build) -> dict:
    """The tables kept under ``key``, or ``build()``'s, kept there for the next run."""
    tables = read_tables(key)
    if tables is None:
        tables = build()
        write_tables(key, tables)
    return tables


def write_tables(key: str | None, tables: dict) -> None:
    """Keep ``tables`` (arrays, None, and floats) under ``key``; a cache that cannot be written
    is skipped."""
    if key is None:
        return
    path = _path(key)
    arrays = {k: np.asarray(v) for k, v in tables.items() if v is not None}
    arrays.update({f"absent:{k}": np.zeros(0) for k, v in tables.items() if v is None})
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".npz.tmp")
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except OSError:
        return
