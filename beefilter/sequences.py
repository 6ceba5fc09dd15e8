"""Annotated cell sequences padded and masked into one dense array, for fitting.

Fitting replays many short, independent cell sequences, so they are laid out sequence-major:
``(num_sequences, max_length)`` arrays, the ``j``-th event of every sequence in column ``j``.
A ``lax.scan`` over columns then filters all sequences at once with dense ``(S, 43)`` steps
and no gather or scatter.  The event order, day counts and clock resets are those of the
replay's planner (``schedule.plan_replay``), so the fitted filter is the replayed one.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .observations import Observations
from .params import Gates
from .schedule import plan_replay


class Sequences(NamedTuple):
    """``(S, L)`` event arrays of ``S`` cell sequences; ``cell`` is ``(S,)``.

    Attributes:
        days: whole days to predict before each event; first: the sequence's first event;
        valid: a real observation (False: padding); sensor, score, confidence: its fields;
        label: annotation 0-4 of the event, -1 if unannotated; row: observation row (-1 padding).
    """

    days: np.ndarray
    first: np.ndarray
    valid: np.ndarray
    sensor: np.ndarray
    score: np.ndarray
    confidence: np.ndarray
    label: np.ndarray
    row: np.ndarray
    cell: np.ndarray


def build_sequences(obs: Observations, num_cells: int, cells: np.ndarray, labels: np.ndarray,
                    gates: Gates = Gates()) -> Sequences:
    """Sequences of the observations of ``cells``.

    Args:
        labels: ``(M,)`` annotation of each observation row (-1 where none).
    """
    cells = np.asarray(cells, dtype=np.int64)
    plan = plan_replay(obs, num_cells, None, gates)
    seq_of = np.full(num_cells + 1, -1)
    seq_of[cells] = np.arange(cells.size)
    cell_slot = plan.cell_of_row()[plan.chunks.cell.reshape(-1)]
    live = (plan.out_index >= 0) & (seq_of[np.minimum(cell_slot, num_cells)] >= 0)
    s = seq_of[cell_slot[live]]
    j = plan.rank[live]
    length = int(j.max(initial=-1)) + 1
    shape = (cells.size, max(length, 1))

    def lay(field, fill, dtype):
        a = np.full(shape, fill, dtype=dtype)
        a[s, j] = field.reshape(-1)[live]
        return a

    c = plan.chunks
    row = lay(plan.out_index, -1, np.int64)
    lab = np.where(row >= 0, labels[np.maximum(row, 0)], -1).astype(np.int8)
    return Sequences(lay(c.days, 0, np.int32), lay(c.first, False, bool), lay(c.is_obs, False, bool),
                     lay(c.sensor, 0, np.int32), lay(c.score, 0.0, np.float32), lay(c.confidence, 1.0, np.float32),
                     lab, row, cells)


def concatenate(parts: list[Sequences]) -> Sequences:
    """Stack sequences of several seasons, padding to the longest."""
    length = max(p.days.shape[1] for p in parts)
    fills = Sequences(0, False, False, 0, 0.0, 1.0, -1, -1, None)

    def pad(a, fill):
        return np.pad(a, ((0, 0), (0, length - a.shape[1])), constant_values=fill)

    fields = [np.concatenate([pad(getattr(p, f), fill) for p in parts]) for f, fill in
              zip(Sequences._fields[:-1], fills[:-1])]
    return Sequences(*fields, np.concatenate([p.cell for p in parts]))
