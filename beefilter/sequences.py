"""Annotated cell sequences padded and masked into one dense array, for fitting.

Fitting replays many short, independent cell sequences, so they are laid out sequence-major:
``(num_sequences, max_length)`` arrays, the ``j``-th event of every sequence in column ``j``.
A ``lax.scan`` over columns then filters all sequences at once with dense ``(S, 43)`` steps
and no gather or scatter.  The event order, day counts and clock resets are those of the
replay's planner (``schedule.plan_replay``), so the fitted filter is the replayed one.

``group_days`` lays the same events out by *day step* for a model that integrates every row
(the generative model of the unsupervised objective): the rows between two predictions are
one column, counted by outcome.  A season with overlapping tiles has 150-300 rows per cell but
only a few dozen day steps, and the scan's cost is its number of columns times the dense
multi-day prediction of each.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .labels import DEFAULT_ANNOTATOR, NUM_CODES
from .observations import Observations
from .outcomes import E_POSITIVE, E_POSITIVE_UNTRACKED, ECHO_OFFSET, OUTCOMES, UNTRACKED_OFFSET
from .params import Gates
from .schedule import bucket, plan_replay
from .sensors import SENSOR_E, positive_outcome
from .untracked import UNTRACKED_GAP_DAYS, UNTRACKED_STEP, untracked_windows


class Sequences(NamedTuple):
    """``(S, L)`` event arrays of ``S`` cell sequences; ``cell`` is ``(S,)``.

    Attributes:
        days: whole days to predict before each event; first: the sequence's first event;
        valid: a real observation (False: padding); sensor, score, confidence: its fields;
        label: annotation 0-4 of the event, -1 if unannotated; row: observation row (-1 padding);
        repeat: int8, 1 on a positive E row after another in the same clock step, the echo
            code on a B or C row (``schedule.Chunks``).
        untracked: ``(S, L, U)`` bool, the days of each event's prediction that carry no day
            weight, the robot down (``schedule.Chunks``; ``U`` is 0 for a season without down-times).
    """

    days: np.ndarray
    first: np.ndarray
    valid: np.ndarray
    sensor: np.ndarray
    score: np.ndarray
    confidence: np.ndarray
    label: np.ndarray
    row: np.ndarray
    repeat: np.ndarray
    cell: np.ndarray
    untracked: np.ndarray


def build_sequences(obs: Observations, num_cells: int, cells: np.ndarray, labels: np.ndarray,
                    gates: Gates = Gates(), down_time_gap: float = UNTRACKED_GAP_DAYS) -> Sequences:
    """Sequences of the observations of ``cells``.

    Args:
        labels: ``(M,)`` annotation of each observation row (-1 where none).
        down_time_gap: a gap longer than this (days) between consecutive rows of the whole
            season is a robot down-time (``beefilter.untracked``); ``inf`` reads none.
    """
    cells = np.asarray(cells, dtype=np.int64)
    plan = plan_replay(obs, num_cells, None, gates, windows=untracked_windows(obs.t, down_time_gap))
    seq_of = np.full(num_cells + 1, -1)
    seq_of[cells] = np.arange(cells.size)
    cell_slot = plan.cell_of_row()[plan.chunks.cell.reshape(-1)]
    live = (plan.out_index >= 0) & (seq_of[np.minimum(cell_slot, num_cells)] >= 0)
    s = seq_of[cell_slot[live]]
    j = plan.rank[live]
    length = int(j.max(initial=-1)) + 1
    shape = (cells.size, max(length, 1))

    def lay(field, fill, dtype):
        a = np.full((*shape, *field.shape[2:]), fill, dtype=dtype)
        a[s, j] = field.reshape(live.size, *field.shape[2:])[live]
        return a

    c = plan.chunks
    row = lay(plan.out_index, -1, np.int64)
    lab = np.where(row >= 0, labels[np.maximum(row, 0)], -1).astype(np.int8)
    return Sequences(lay(c.days, 0, np.int32), lay(c.first, False, bool), lay(c.is_obs, False, bool),
                     lay(c.sensor, 0, np.int32), lay(c.score, 0.0, np.float32), lay(c.confidence, 1.0, np.float32),
                     lab, row, lay(c.repeat, 0, np.int8), cells, lay(c.untracked, False, bool))


def concatenate(parts: list[Sequences]) -> Sequences:
    """Stack sequences of several seasons, padding to the longest (and to the widest
    ``untracked``)."""
    length = max(p.days.shape[1] for p in parts)
    width = max(p.untracked.shape[2] for p in parts)
    parts = [padded(p, p.days.shape[0], length, width) for p in parts]
    return Sequences(*(np.concatenate([getattr(p, f) for p in parts]) for f in Sequences._fields))


# what an event that is not a row holds in each field; a sequence of no rows has cell -1
_PADDING = Sequences(0, False, False, 0, 0.0, 1.0, -1, -1, 0, -1, False)
_EVENT_FIELDS = ("days", "first", "valid", "sensor", "score", "confidence", "label", "row", "repeat")


def padded(seq: Sequences, num: int, length: int, width: int | None = None) -> Sequences:
    """``seq`` ``(S, L)`` padded to ``(num, length)`` (at least as large) with events that are
    not rows (``valid`` False) and sequences of no rows (cell -1), which add nothing to a loss,
    its gradient or its terms; ``untracked`` to ``width`` days (default its own)."""
    extra_s, extra_l = num - seq.days.shape[0], length - seq.days.shape[1]
    extra_u = 0 if width is None else width - seq.untracked.shape[2]
    fields = {f: np.pad(getattr(seq, f), ((0, extra_s), (0, extra_l)), constant_values=getattr(_PADDING, f))
              for f in _EVENT_FIELDS}
    return Sequences(**fields, cell=np.pad(np.asarray(seq.cell), (0, extra_s), constant_values=_PADDING.cell),
                     untracked=np.pad(np.asarray(seq.untracked), ((0, extra_s), (0, extra_l), (0, extra_u))))


def bucketed(seq: Sequences) -> Sequences:
    """``padded`` to the next size of ``schedule.bucket``'s grid in both dimensions (at most
    12.5 % larger each), so that the fits of seasons of about the same size share one compiled
    program (through JAX's persistent compilation cache, ``beefilter.cache``)."""
    num, length = seq.days.shape
    return padded(seq, bucket(num), bucket(length), bucket(seq.untracked.shape[2]) if seq.untracked.shape[2] else 0)


class DaySteps(NamedTuple):
    """``(S, T)`` day steps of ``S`` cell sequences (``group_days``); ``cell`` is ``(S,)``.

    Attributes:
        days: whole days to predict before the step; first: the step starts its sequence.
        counts: ``(S, T, 16)`` float32: the step's rows by outcome, in the order of
            ``outcomes.OUTCOMES``: B positive, B negative, C positive, C negative, E positive, E
            negative, then the four B and C outcomes of rows that agree with the previous row of
            their sensor in the scan and the four of rows that differ from it
            (``echo.echo_codes``), then E positive and negative in an untracked clock step.
        e_confidence, e_valid: ``(S, T, E)`` the position confidence of each positive E row of
            the step (the only likelihood that reads more than the outcome), and which are rows.
        untracked: ``(S, T, U)`` bool, the days of the step's prediction that carry no day
            weight (``Sequences``).
        e_untracked: ``(S, T, E)`` bool, the positive E rows that fell in an untracked clock
            step (their code's ``untracked.UNTRACKED_STEP``).
        labels: ``(S, T, labels.NUM_CODES)`` float32, the step's label rows by code
            (``beefilter.labels``), for the joint objective; None without.
        annotator: ``(2,)`` float32, how the annotator sees capped brood (``labels.annotator_rates``:
            the share of its rows labelled capped, the rate of those labels per day).
    """

    days: np.ndarray
    first: np.ndarray
    counts: np.ndarray
    e_confidence: np.ndarray
    e_valid: np.ndarray
    cell: np.ndarray
    untracked: np.ndarray
    e_untracked: np.ndarray
    labels: np.ndarray | None = None
    annotator: np.ndarray | None = None


def group_days(seq: Sequences, gates: Gates = Gates(), codes: np.ndarray | None = None,
               annotator: tuple[float, float] | None = None) -> DaySteps:
    """``seq`` by day step: one column per prediction (an event that starts a sequence or
    predicts at least one day, with the events after it that predict none), its rows counted
    by outcome (thresholded as the filters threshold them, ``sensors.positive_outcome``).

    A filter that integrates every row with no mixture (the unsupervised objective's
    generative model) gives the same log-likelihood on both layouts: a step's rows update
    one predicted belief in turn, their normalisers multiply to that of the product of their
    likelihoods, and a row's likelihood is its outcome's, but for a positive E row's
    egg-day-1 entry, affine in its position confidence (``objectives.day_step_log_likelihood``).

    ``codes``: ``(S, L)`` each event's label code (``beefilter.labels``, -1 for none; laid out
    as ``seq``), counted into ``labels`` for the joint objective, with the ``annotator``'s
    rates (``labels.annotator_rates``).
    """
    valid = np.asarray(seq.valid, bool)  # a sequence's events come first, then its padding
    col = np.broadcast_to(np.arange(valid.shape[1]), valid.shape)
    starts = valid & (np.asarray(seq.first, bool) | (np.asarray(seq.days) > 0) | (col == 0))
    step = np.cumsum(starts, axis=1) - 1
    s_idx, e_idx = np.nonzero(valid)
    step_of = step[s_idx, e_idx]
    shape = (valid.shape[0], max(int(step_of.max(initial=-1)) + 1, 1))
    sensor, score = np.asarray(seq.sensor)[s_idx, e_idx], np.asarray(seq.score)[s_idx, e_idx]
    outcome = 2 * sensor + ~positive_outcome(sensor, score, gates)
    code = np.asarray(seq.repeat)[s_idx, e_idx]
    for echo, offset in ECHO_OFFSET.items():
        outcome = np.where((sensor != SENSOR_E) & (code == echo), outcome + offset, outcome)
    e_untracked_row = (sensor == SENSOR_E) & ((code & UNTRACKED_STEP) > 0)
    outcome = np.where(e_untracked_row, outcome + UNTRACKED_OFFSET, outcome)
    counts = np.zeros((*shape, len(OUTCOMES)), np.float32)
    np.add.at(counts, (s_idx, step_of, outcome), 1.0)
    # each positive E row's place among its step's
    e = (outcome == E_POSITIVE) | (outcome == E_POSITIVE_UNTRACKED)
    es, et = s_idx[e], step_of[e]
    key = es * shape[1] + et
    rank = np.arange(key.size) - np.searchsorted(key, key)  # events are in order: key is sorted
    width = max(int(rank.max(initial=-1)) + 1, 1)
    e_conf, e_valid = np.ones((*shape, width), np.float32), np.zeros((*shape, width), bool)
    e_conf[es, et, rank] = np.asarray(seq.confidence)[s_idx[e], e_idx[e]]
    e_valid[es, et, rank] = True
    e_untracked = np.zeros((*shape, width), bool)
    e_untracked[es, et, rank] = e_untracked_row[e]
    days, first = np.zeros(shape, np.int32), np.zeros(shape, bool)
    untracked = np.zeros((*shape, np.shape(seq.untracked)[2]), bool)
    head = starts[s_idx, e_idx]
    days[s_idx[head], step_of[head]] = np.asarray(seq.days)[s_idx[head], e_idx[head]]
    first[s_idx[head], step_of[head]] = np.asarray(seq.first)[s_idx[head], e_idx[head]]
    untracked[s_idx[head], step_of[head]] = np.asarray(seq.untracked)[s_idx[head], e_idx[head]]
    labels = None
    if codes is not None:
        code = np.asarray(codes)[s_idx, e_idx]
        labels = np.zeros((*shape, NUM_CODES), np.float32)
        np.add.at(labels, (s_idx[code >= 0], step_of[code >= 0], code[code >= 0]), 1.0)
        annotator = np.asarray(DEFAULT_ANNOTATOR if annotator is None else annotator, np.float32)
    return DaySteps(days, first, counts, e_conf, e_valid, seq.cell, untracked, e_untracked, labels,
                    None if labels is None else annotator)


def padded_steps(steps: DaySteps, num: int, length: int, width: int, untracked_width: int | None = None) -> DaySteps:
    """``steps`` ``(S, T)`` (``(S, T, E)`` positive E rows) padded to ``(num, length, width)``
    with steps of no rows and sequences of none (cell -1): ``padded`` for the day-step layout;
    ``untracked`` to ``untracked_width`` days (default its own)."""
    s, t, e = steps.e_valid.shape
    u = steps.untracked.shape[2]
    two = ((0, num - s), (0, length - t))
    return DaySteps(np.pad(steps.days, two), np.pad(steps.first, two, constant_values=False),
                    np.pad(steps.counts, (*two, (0, 0))),
                    np.pad(steps.e_confidence, (*two, (0, width - e)), constant_values=1.0),
                    np.pad(steps.e_valid, (*two, (0, width - e)), constant_values=False),
                    np.pad(np.asarray(steps.cell), (0, num - s), constant_values=_PADDING.cell),
                    np.pad(steps.untracked, (*two, (0, (u if untracked_width is None else untracked_width) - u))),
                    np.pad(steps.e_untracked, (*two, (0, width - e)), constant_values=False),
                    None if steps.labels is None else np.pad(steps.labels, (*two, (0, 0))), steps.annotator)


def bucketed_steps(steps: DaySteps) -> DaySteps:
    """``padded_steps`` to the next size of ``schedule.bucket``'s grid in sequences and steps
    (``bucketed`` for the day-step layout), and to the next power of two in positive E rows per
    step (2-3 in a season, differing between seeds; only a sum over them reads that axis)."""
    s, t, e = steps.e_valid.shape
    u = steps.untracked.shape[2]
    return padded_steps(steps, bucket(s), bucket(t), 1 << (e - 1).bit_length(), bucket(u) if u else 0)
