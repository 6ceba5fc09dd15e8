"""The compiled season replay (``replay.cc``) on numpy arrays, through ctypes.

Same contract and outputs as ``beefilter.replay.replay`` for every model of
``beefilter.model``.  Each core owns a range of cells and reads the whole time-ordered stream
once, applying its own cells' events
to their packed belief-and-clock rows and taking each day's snapshot when the stream crosses
that day: no host plan, no sort, no padding.  The model's tables (chain, likelihood row per
outcome, first belief, day weights) are built here with the same JAX functions the jitted
replay uses, so both read one definition of the model.  ctypes releases the GIL for the call;
a replay split into ``segments`` pieces of the stream reports progress and can be interrupted
between them.  Working memory beyond the outputs: one 192-byte row and one float per cell.
"""
from __future__ import annotations

import ctypes
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from .. import states as S
from ..echo import AGREES, DIFFERS, SCAN_DAYS
from ..generative import STORAGE_LANES, fold_storage
from ..model import PAPER, BroodModel, rows_per_setting
from ..observations import Observations
from ..outcomes import (E_REPEAT, E_REPEAT_UNTRACKED, ECHO_OFFSET, REPLAY_OUTCOMES, UNTRACKED_OFFSET,
                        outcome_arrays)
from ..params import Gates, ModelParams
from ..transition import build_chain, transition_matrix
from ..untracked import UNTRACKED_GAP_DAYS, untracked_windows
from . import available, library, unavailable_reason
from ..tables_cache import kept_tables, tables_key

_F = ctypes.POINTER(ctypes.c_float)
_D = ctypes.POINTER(ctypes.c_double)
_I64 = ctypes.POINTER(ctypes.c_int64)
_I32 = ctypes.POINTER(ctypes.c_int32)
_U8 = ctypes.POINTER(ctypes.c_uint8)


class _Model(ctypes.Structure):
    _fields_ = [("advance", _F), ("to_other", _F), ("entry", _F), ("start", _F), ("storage_start", _F),
                ("start_group", _I32), ("day_weight", _F),
                ("rows", _F), ("egg_slope", _F), ("storage_rows", _F), ("storage_step", _F),
                ("free_storage_step", _F), ("untracked_start", _D), ("untracked_end", _D),
                ("num_untracked", ctypes.c_int64),
                ("uncertainty", ctypes.c_float), ("backfill", ctypes.c_float),
                ("b_positive", ctypes.c_float), ("c_positive", ctypes.c_float), ("c_if_larva", ctypes.c_float),
                ("c_otherwise", ctypes.c_float), ("c_if_capped", ctypes.c_float), ("e_positive", ctypes.c_float),
                ("scan_days", ctypes.c_double), ("gated", ctypes.c_int32), ("egg_first", ctypes.c_int32), ("normalise_class", ctypes.c_int32)]


class _Stream(ctypes.Structure):
    _fields_ = [("t", _D), ("cell", _I64), ("sensor", _U8), ("score", _F), ("confidence", _F), ("days", _D),
                ("num_cells", ctypes.c_int64), ("num_days", ctypes.c_int64)]


class _Outputs(ctypes.Structure):
    _fields_ = [("posterior", _F), ("integrated", _U8), ("log_normalizer", _F), ("daily", _F),
                ("daily_observed", _U8), ("state", _F), ("next_day", _I64), ("echo", _D), ("filled", _F)]


def _aligned_rows(n: int, width: int) -> np.ndarray:
    """An ``(n, width)`` float32 array whose rows start on 64-byte boundaries (width * 4 % 64 == 0)."""
    raw = np.empty(n * width + 16, np.float32)
    skip = (-raw.ctypes.data % 64) // 4
    return raw[skip:skip + n * width].reshape(n, width)


def _ptr(a: np.ndarray, kind):
    return a.ctypes.data_as(kind)


# ClassProbs in replay.cc sums fixed state ranges: other 0, egg 1-3, larva 4-15, capped 16-42.
assert np.array_equal(S.STATE_CLASS, np.repeat([S.OTHER, S.EGG, S.LARVA, S.CAPPED], [1, 3, 12, 27]))


_OUTCOMES = len(REPLAY_OUTCOMES)  # rows of the kernel's likelihood tables (replay.cc: Model::rows)
# replay.cc picks a row by these offsets (kAgreesOffset, kDiffersOffset, kUntrackedOffset, kERepeat, ...)
assert (ECHO_OFFSET[AGREES], ECHO_OFFSET[DIFFERS], UNTRACKED_OFFSET, E_REPEAT, E_REPEAT_UNTRACKED) == (6, 10, 10, 16, 17)


def _lib():
    if not available():
        raise RuntimeError(f"beefilter's compiled kernels are unavailable: {unavailable_reason()}")
    lib = library()
    abi = (ctypes.sizeof(_Model) << 16) | (ctypes.sizeof(_Stream) << 8) | ctypes.sizeof(_Outputs)
    lib.beefilter_replay_abi.restype = ctypes.c_int64
    if lib.beefilter_replay_abi() != abi:
        raise RuntimeError("beefilter/native/replay.cc and replay.py disagree on their structures")
    return lib


def _model_arrays(params: ModelParams, gates: Gates, model: BroodModel) -> dict:
    """``model_tables``' arrays as JAX values, traced once (``_model_arrays_jit``)."""
    chain = build_chain(params, jnp.float32)
    # every outcome a row can have, in the kernel's order (beefilter.outcomes)
    sensor, score, repeat = (jnp.asarray(a) for a in outcome_arrays(REPLAY_OUTCOMES))
    (at0, storage), (at1, _) = rows_per_setting(model, params, sensor, score, [(0.0, repeat), (1.0, repeat)], gates,
                                                jnp.float32)
    start, store = model.first(params, transition_matrix(chain))
    weight = model.day_weight(params, jnp.float32)
    return {"advance": chain.advance, "to_other": chain.to_other, "entry": chain.entry_weight,
            "start": start[None], "day_weight": weight, "rows": at0,
            "egg_slope": at1[:, S.EGG_FIRST] - at0[:, S.EGG_FIRST],
            "storage_rows": storage if model.storage else None,
            "storage_start": store[None], "storage_step": model.storage_step(params, jnp.float32),
            "free_storage_step": model.storage_step(params, jnp.float32, tracked=False),
            "backfill": model.backfill(params, jnp.float32)}


# One compiled program for the tables, not one per operation: evaluated op by op they took
# 4.9 s of a 7 s cold replay here, compiling 85 small programs (python -m cProfile).
_model_arrays_jit = jax.jit(_model_arrays, static_argnames=("gates", "model"))


def model_tables(params: ModelParams, gates: Gates, model: BroodModel) -> dict[str, np.ndarray]:
    """The arrays the kernel reads (float32), from the model's own functions
    (``beefilter.model``, as the jitted replay reads them): the likelihood row of each
    outcome (``replay.cc``: ``Model::rows``) at position confidence 0, the slope in the confidence of its egg-day-1 entry (the
    only entry that reads it, affinely), the first belief, the day weight, and for a model
    with storage cells a storage cell's likelihood of each outcome ``(18, 3)``, its first
    weights and its day step ``(3, 3)`` (and the same without its day weight, for untracked days) (the first belief as a one-row table: ``start``
    ``(1, 43)``, ``storage_start`` ``(1, 3)``).  Kept on disk for the next run at the same
    parameters (``beefilter.tables_cache``)."""
    return kept_tables(tables_key(model, params, gates), lambda: _built_tables(params, gates, model))


def _built_tables(params: ModelParams, gates: Gates, model: BroodModel) -> dict[str, np.ndarray]:
    arrays = dict(_model_arrays_jit(params, gates, model))
    scalars = {"backfill": float(arrays.pop("backfill"))}
    tables = {k: None if v is None else np.ascontiguousarray(v, np.float32) for k, v in arrays.items()}
    for name, shape in _SHAPES.items():  # the kernel reads these many floats, whatever the model says
        if tables[name] is not None and tables[name].shape != shape:
            raise ValueError(f"model {model.name!r}: {name} of shape {tables[name].shape}, expected {shape}")
    return {**tables, **scalars}


_SHAPES = {"start": (1, S.NUM_STATES), "storage_start": (1, STORAGE_LANES), "storage_step": (STORAGE_LANES,) * 2,
           "free_storage_step": (STORAGE_LANES,) * 2,
           "rows": (_OUTCOMES, S.NUM_STATES), "storage_rows": (_OUTCOMES, STORAGE_LANES)}


def replay_native(obs: Observations, num_cells: int, days: np.ndarray, params: ModelParams | None = None,
                  gates: Gates = Gates(), model: BroodModel = PAPER, segments: int = 1,
                  progress: Callable[[float], None] | None = None, first=None,
                  down_time_gap: float = UNTRACKED_GAP_DAYS):
    """Replay a validated stream; returns the ``ReplayResult`` of ``beefilter.replay.replay``.
    ``first``: ``premap.FirstBeliefs``, each cell's belief at its first row (None: the model's);
    ``down_time_gap`` as ``replay``'s."""
    from ..replay import ReplayResult

    lib = _lib()
    m, n, d = len(obs), num_cells, len(days)
    params = model.default_params() if params is None else params
    tables = model_tables(params, gates, model)
    if first is not None:
        weight = model.first_weight(params, jnp.float32)  # the first step's, as in model.first
        table = first.table if weight is None else first.table * np.asarray(weight, np.float32)
        tables["start"] = np.ascontiguousarray(table[:, :S.NUM_STATES], np.float32)
        tables["storage_start"] = np.ascontiguousarray(table[:, S.NUM_STATES:], np.float32)
        group = np.ascontiguousarray(first.group, np.int32)
        if group.shape != (n,) or (group < 0).any() or (group >= len(tables["start"])).any():
            raise ValueError(f"first: group of shape {group.shape} with rows outside the table of "
                             f"{len(tables['start'])}, expected ({n},)")
    windows = untracked_windows(obs.t, down_time_gap)  # the robot's down-times, from the whole stream
    w_start, w_end = (np.ascontiguousarray(windows[:, i], np.float64) for i in (0, 1))
    md = _Model(
        _ptr(tables["advance"], _F), _ptr(tables["to_other"], _F), _ptr(tables["entry"], _F),
        _ptr(tables["start"], _F), _ptr(tables["storage_start"], _F),
        _ptr(group, _I32) if first is not None else None,
        _ptr(tables["day_weight"], _F) if tables["day_weight"] is not None else None,
        _ptr(tables["rows"], _F), _ptr(tables["egg_slope"], _F),
        _ptr(tables["storage_rows"], _F) if tables["storage_rows"] is not None else None,
        _ptr(tables["storage_step"], _F), _ptr(tables["free_storage_step"], _F),
        _ptr(w_start, _D), _ptr(w_end, _D), len(windows),
        float(np.float32(model.uncertainty(params))), tables["backfill"],
        *(float(np.float32(g)) for g in (gates.b_positive, 0.5, gates.c_if_larva, gates.c_otherwise,
                                         gates.c_if_capped, gates.e_positive)), SCAN_DAYS,
        int(model.gated), S.EGG_FIRST, int(tables["day_weight"] is not None))
    t = np.ascontiguousarray(obs.t, np.float64)
    cell = np.ascontiguousarray(obs.cell, np.int64)
    sensor = np.ascontiguousarray(obs.sensor, np.uint8)
    score = np.ascontiguousarray(obs.score, np.float32)
    conf = np.ascontiguousarray(obs.position_confidence, np.float32)
    days = np.ascontiguousarray(days, np.float64)
    stream = _Stream(_ptr(t, _D), _ptr(cell, _I64), _ptr(sensor, _U8), _ptr(score, _F), _ptr(conf, _F),
                     _ptr(days, _D), n, d)
    posterior = np.empty((m, S.NUM_CLASSES), np.float32)
    integrated = np.empty(m, np.uint8)
    log_norm = np.empty(m, np.float32)
    daily = np.empty((d, n, S.NUM_CLASSES), np.float32)  # every entry written by the kernel's cores
    observed = np.empty((d, n), np.uint8)
    state = _aligned_rows(n, 48)  # each cell's belief and clock (replay.cc: CellState)
    filled = np.empty(n, np.float32)  # each cell's back-filled lane
    lib.beefilter_replay_init(_ptr(state, _F), _ptr(filled, _F), ctypes.c_int64(n))
    next_day = np.zeros(1, np.int64)
    # each cell's last B and C row (time, outcome), kept only where the model scores echoes
    echo = np.full((n, 4), -np.inf) if model.echoes and float(params.scan_echo) != 0.0 else None
    out = _Outputs(_ptr(posterior, _F), _ptr(integrated, _U8), _ptr(log_norm, _F), _ptr(daily, _F),
                   _ptr(observed, _U8), _ptr(state, _F), _ptr(next_day, _I64),
                   _ptr(echo, _D) if echo is not None else None, _ptr(filled, _F))
    segments = max(1, min(segments, m))
    edges = np.linspace(0, m, segments + 1).astype(np.int64)
    for s in range(segments):
        lib.beefilter_replay_piece(ctypes.byref(md), ctypes.byref(stream), ctypes.byref(out),
                                   ctypes.c_int64(edges[s]), ctypes.c_int64(edges[s + 1]), ctypes.c_int32(s == segments - 1))
        if progress is not None:
            progress((s + 1) / segments)
    # The rows hold the belief in lanes 0-42, open storage in 43, the clock in 44-46 and capped
    # honey in 47 (replay.cc: CellState; lane 46 the days done times 4, plus 2 in the first step,
    # plus 1 after an E row in the step), the back-filled lane apart; the final state is a view of them, not a copy (fresh memory is slow to fault in
    # on this VM).
    final = state[:, :S.NUM_STATES]
    anchor = np.ascontiguousarray(state[:, 44:46]).view(np.float64)[:, 0]
    done = np.ascontiguousarray(state[:, 46:47]).view(np.int32)[:, 0] >> 2
    clock = anchor + done  # NaN where never observed
    if model.storage:  # the storage lanes folded into *other*, the last prediction normalised
        final = np.asarray(fold_storage(final, np.column_stack([state[:, S.NUM_STATES], state[:, 47], filled])))
    return ReplayResult(posterior, integrated.astype(bool), log_norm, days, daily, observed.astype(bool),
                        final, clock)
